"""``python -m fusionvo.report DIR``."""

from fusionvo.report.cli import main

if __name__ == "__main__":
    main()
