"""``python experiments/run_study.py ARGS`` runs ``python -m fusionvo.study ARGS`` (conf/study.yaml)."""
from fusionvo.study.__main__ import main

if __name__ == "__main__":
    raise SystemExit(main())
