"""``python -m fusionvo.study [KEY=VALUE ...] [-- TRAIN_OVERRIDE ...]``: run the study of ``conf/study.yaml``.

Before ``--``: Hydra-style overrides of ``conf/study.yaml`` (``study=quick``, ``study.seeds=[0,1,2]``,
``resume=true``); after it: ``fusionvo.train`` overrides appended to ``study.overrides`` (``trainer=gpu``).
Bad input is one ``error:`` line and exit code 2 (:mod:`fusionvo.utils.cli`).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from fusionvo.utils.cli import run_main

# the flags of the former experiments/run_study.py, and what says the same now
FORMER_FLAGS = {"--quick": "study=quick", "--seeds": "study.seeds=[0,1,2]", "--resume": "resume=true",
                "--retry-failed": "retry_failed=true", "--sweep-dir": "sweep_dir=PATH", "--name": "study.name=NAME",
                "--results-dir": "results_dir=PATH", "--report-only": "report_only=true",
                "--archive-only": "archive_only=true", "--dry-run": "dry_run=true",
                "--depth-start": "study.start.use=false or study.start.checkpoint=PATH",
                "--pose-start": "study.pose_init=start"}


def split_argv(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """``(study overrides, train overrides)``: the arguments before and after ``--``."""
    argv = list(argv)
    if "--" in argv:
        cut = argv.index("--")
        return argv[:cut], argv[cut + 1:]
    return argv, []


def run_study(argv: list[str]) -> int:
    """Compose ``conf/study.yaml`` with the command line ``argv`` and run it."""
    overrides, extra = split_argv(argv)
    if any(arg in ("-h", "--help") for arg in overrides):
        print(__doc__)
        return 0
    for arg in overrides:
        if arg.startswith("-"):
            flag = arg.split("=", 1)[0]
            hint = f": give {FORMER_FLAGS[flag]}" if flag in FORMER_FLAGS else ""
            raise ValueError(f"{arg}: the study takes KEY=VALUE overrides of conf/study.yaml{hint}")
    from fusionvo.study.runner import run
    from fusionvo.study.spec import load_study

    study, options, choice = load_study(overrides, extra)
    try:
        return run(study, options, command=argv, config=choice)
    except RuntimeError as err:  # the shared start failed although its input was fine: one line, exit 1
        print(f"error: {err}", file=sys.stderr)
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study of ``argv`` (None: ``sys.argv[1:]``): 0 when done, else ``SystemExit`` with its code."""
    code = run_main(run_study, argv, prog="fusionvo.study")
    if code:
        raise SystemExit(code)
    return 0


if __name__ == "__main__":
    sys.exit(main())
