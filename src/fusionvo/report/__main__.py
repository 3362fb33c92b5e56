"""``python -m fusionvo.report DIR``."""

from fusionvo.report.cli import main

main()
