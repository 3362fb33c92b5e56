"""The fusion study as part of the package: ``python -m fusionvo.study`` (``conf/study.yaml``).

``conf/study/<name>.yaml`` holds what gives a study its meaning (experiment, shared start, frozen depth
steps, pose start rule, rows, seeds, overrides, results name, commit); the modules:

- :mod:`fusionvo.study.spec`: the study config (:class:`Study`, :class:`Options`);
- :mod:`fusionvo.study.commands`: its jobs and the ``fusionvo.train`` commands that train them;
- :mod:`fusionvo.study.start`: the shared start, trained once and cached by fingerprint;
- :mod:`fusionvo.study.checkout`: the code that trains it (this checkout, or a worktree of ``study.commit``);
- :mod:`fusionvo.study.records`: job records copied to and from ``experiments/results/<name>/jobs/``;
- :mod:`fusionvo.study.runner`: starts, multiruns, held-out tests, report, publish;
- :mod:`fusionvo.study.reproduce`: one published job trained again and its cells compared.

The names of :mod:`fusionvo.study.start` load on first use, so ``python -m fusionvo.study.start`` runs
that module fresh.
"""

from typing import Any

from fusionvo.study.commands import Job, compose_job, jobs, multirun_command, seed_commands
from fusionvo.study.spec import Options, Study, load_study

_START_NAMES = ("CHECKPOINT_NAME", "FINGERPRINT_SECTIONS", "PRETRAIN_EXPERIMENT", "RECORD_NAME", "cached_depth_start",
                "compose_pretrain_config", "depth_start_fingerprint", "depth_weights_digest", "ensure_depth_start",
                "named_by_weights", "run_pretrain", "start_identity")


def __getattr__(name: str) -> Any:
    if name in _START_NAMES:
        from fusionvo.study import start

        return getattr(start, name)
    raise AttributeError(f"module 'fusionvo.study' has no attribute {name!r}")

__all__ = [
    "CHECKPOINT_NAME", "FINGERPRINT_SECTIONS", "PRETRAIN_EXPERIMENT", "RECORD_NAME", "Job", "Options", "Study",
    "cached_depth_start", "compose_job", "compose_pretrain_config", "depth_start_fingerprint",
    "depth_weights_digest", "ensure_depth_start", "jobs", "load_study", "multirun_command", "seed_commands", "named_by_weights",
    "run_pretrain", "start_identity",
]
