"""Regenerate the fusion study with one command: train every variant, tabulate, publish.

    python experiments/run_study.py                         # experiment=fusion_study, seed 0
    python experiments/run_study.py --seeds 0,1,2           # mean ± std over three seeds
    python experiments/run_study.py --quick                 # a minutes-long smoke run of the pipeline
    python experiments/run_study.py -- trainer=gpu data.root=/data/kitti   # extra Hydra overrides
    python experiments/run_study.py --resume                # go on with the latest study of this name
    make study ARGS="--seeds 0,1,2"

Steps: (0) the shared depth start (``--depth-start auto``, the default): ``experiment=depth_pretrain``
trained once and cached under ``data/depth_start/<fingerprint>/`` (:mod:`fusionvo.study`), reused while
the data and its config are unchanged; every job then gets ``model.depth_init=<checkpoint>`` and
``model.depth_frozen_steps=200``;
(1) ``python -m fusionvo.train -m experiment=fusion_study hydra.sweep.dir=<sweep>``
(one job per study row of ``conf/variant/`` and seed); (2) ``python -m fusionvo.report <sweep>``; (3) copy
``report.md``, ``report.csv`` and ``plots/`` to ``experiments/results/<name>/`` together with
``study.json`` (the command, the sweep folder, the commit, the date).

Resume: every job runs with ``skip_completed=true``, so a study run again on the same sweep folder
(``--resume``: the latest one of ``--name``, or ``--sweep-dir``) keeps each job whose run directory holds
a ``metrics.json`` of the same composed config (its ``config_hash``) and trains the others: a killed
study loses at most the job in flight. A failed job stays failed unless ``--retry-failed``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "experiments" / "results"
SWEEPS = REPO / "logs" / "study"

# --quick: every variant for 2 optimiser steps on a tiny synthetic set of its own (never the
# default dataset folder, which the generator would otherwise re-render at the tiny size).
QUICK_OVERRIDES: tuple[str, ...] = (
    "data.root=${paths.data_dir}/synthetic_study_quick",
    "data.synthetic.height=64",
    "data.synthetic.width=192",
    "data.synthetic.num_train=2",
    "data.synthetic.num_val=1",
    "data.synthetic.num_test=1",
    "data.synthetic.frames=[24,24]",
    "data.synthetic.supersample=1",
    "data.synthetic.hard_cases=false",
    "data.synthetic.workers=1",
    "data.height=64",
    "data.width=192",
    "data.batch_size=2",
    "data.num_workers=0",
    "trainer.max_steps=2",
    "trainer.max_time=null",
    "trainer.enable_model_summary=false",
    "callbacks.progress_bar=null",
    "callbacks.model_summary=null",
    "callbacks.last_checkpoint.every_n_train_steps=2",
    "model.log_images_every_n_steps=0",
)


# From the depth start, the depth net is held for this many first steps: the untrained pose net's
# first poses otherwise undo the start (mlf from the 2,400-step start: test abs_rel 0.279 without,
# 0.205 with 200 frozen steps; experiments/results/depth_start_cpu.md).
DEPTH_START_FROZEN_STEPS = 200


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds {text!r}: expected a comma list of integers, e.g. 0,1,2") from None
    if not seeds:
        raise argparse.ArgumentTypeError("--seeds: give at least one seed")
    return seeds


def train_command(
    sweep_dir: Path, seed: int, quick: bool, extra: Sequence[str], depth_init: Path | None = None,
    retry_failed: bool = False,
) -> list[str]:
    """The ``fusionvo.train`` multirun of one seed of the study (finished jobs are kept, not retrained).

    One multirun per seed, all in ``sweep_dir`` (jobs ``seed<S>-<n>``): a study stopped part-way has
    every variant of its first seeds rather than every seed of its first variants.
    """
    return [
        sys.executable, "-m", "fusionvo.train", "-m", "experiment=fusion_study",
        f"hydra.sweep.dir={sweep_dir}", f"seed={seed}", f"hydra.sweep.subdir=seed{seed}-${{hydra.job.num}}",
        "skip_completed=true", f"skip_failed={'false' if retry_failed else 'true'}",
        *(QUICK_OVERRIDES if quick else ()), *extra,
        *([f"model.depth_init={depth_init}", f"model.depth_frozen_steps={DEPTH_START_FROZEN_STEPS}"]
          if depth_init is not None else []),
    ]


def resolve_depth_start(choice: str, quick: bool, extra: Sequence[str]) -> tuple[Path | None, dict | None]:
    """``--depth-start``: ``none`` (fresh depth nets), a checkpoint path, or ``auto`` (the cached pretraining)."""
    if choice == "none":
        return None, None
    if choice != "auto":
        path = Path(choice).resolve()
        if not path.is_file():
            raise SystemExit(f"error: --depth-start {choice}: no such checkpoint file")
        return path, {"checkpoint": str(path), "source": "given"}
    from fusionvo.study import ensure_depth_start

    ckpt, record = ensure_depth_start([*(QUICK_OVERRIDES if quick else ()), *extra], root_dir=REPO)
    summary = {key: record.get(key) for key in ("checkpoint", "fingerprint", "reused", "wall_seconds", "test_depth")}
    print(f"[study] depth start: {ckpt} ({'reused' if record['reused'] else 'trained now'})", flush=True)
    return ckpt, {**summary, "source": "experiment=depth_pretrain"}


def latest_sweep(name: str) -> Path | None:
    """The newest study folder ``logs/study/<name>/<date_time>`` (None when there is none)."""
    folders = sorted(p for p in (SWEEPS / name).glob("*") if p.is_dir()) if (SWEEPS / name).is_dir() else []
    return folders[-1] if folders else None


def git_commit() -> str | None:
    """The checked-out commit (read-only), or None outside a git checkout."""
    done = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else None


def publish(sweep_dir: Path, results_dir: Path, provenance: dict) -> list[Path]:
    """Copy the report of ``sweep_dir`` (report.md, report.csv, plots/) into ``results_dir``.

    The previous contents of ``results_dir`` are replaced, so the folder always holds one study.

    Raises:
        FileNotFoundError: ``sweep_dir`` has no report.md (run ``fusionvo.report`` first).
    """
    sources = [sweep_dir / "report.md", sweep_dir / "report.csv"]
    missing = [p for p in sources if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{missing[0]} not found: run `python -m fusionvo.report {sweep_dir}` first")
    if results_dir.exists():
        shutil.rmtree(results_dir)
    results_dir.mkdir(parents=True)
    written = [Path(shutil.copy2(p, results_dir / p.name)) for p in sources]
    if (sweep_dir / "plots").is_dir():
        shutil.copytree(sweep_dir / "plots", results_dir / "plots")
        written += sorted((results_dir / "plots").glob("*.png"))
    study = results_dir / "study.json"
    study.write_text(json.dumps(provenance, indent=2) + "\n")
    return [*written, study]


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:  # everything after -- goes to fusionvo.train unchanged
        cut = argv.index("--")
        argv, extra = argv[:cut], argv[cut + 1:]
    parser = argparse.ArgumentParser(description="Train the fusion study, tabulate it, publish the report.")
    parser.add_argument("--name", default=None, help="results folder name (default fusion_study[_quick])")
    parser.add_argument("--seeds", type=parse_seeds, default=[0], help="comma list, e.g. 0,1,2 (default 0)")
    parser.add_argument("--quick", action="store_true", help="tiny data and 2 steps per job: checks the pipeline")
    parser.add_argument("--sweep-dir", type=Path, default=None,
                        help="multirun folder (default logs/study/<name>/<date_time>)")
    parser.add_argument("--results-dir", type=Path, default=None, help="default experiments/results/<name>")
    parser.add_argument("--report-only", action="store_true", help="skip training: report on --sweep-dir")
    parser.add_argument("--resume", action="store_true",
                        help="go on with the latest study of --name (or --sweep-dir): finished jobs are kept")
    parser.add_argument("--retry-failed", action="store_true", help="train the jobs that failed once more")
    parser.add_argument("--dry-run", action="store_true", help="print the training command and stop")
    parser.add_argument("--depth-start", default="auto",
                        help="auto: the cached experiment=depth_pretrain checkpoint (trained if missing); "
                             "none: fresh depth nets; or a checkpoint path (default auto)")
    args = parser.parse_args(argv)

    name = args.name or ("fusion_study_quick" if args.quick else "fusion_study")
    stamp = dt.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    if args.resume and args.sweep_dir is None:
        args.sweep_dir = latest_sweep(name)
        if args.sweep_dir is None:
            parser.error(f"--resume: no earlier study under {SWEEPS / name}")
        print(f"[study] resuming {args.sweep_dir}", flush=True)
    sweep_dir = (args.sweep_dir or SWEEPS / name / stamp).resolve()
    results_dir = (args.results_dir or RESULTS / name).resolve()
    commit = git_commit()  # before training: a long study may outlive the checkout's HEAD
    if args.dry_run:
        for seed in args.seeds:
            print(" ".join(train_command(sweep_dir, seed, args.quick, extra, retry_failed=args.retry_failed)))
        return 0
    depth_init, depth_start = (None, None) if args.report_only else resolve_depth_start(
        args.depth_start, args.quick, extra)
    commands = [train_command(sweep_dir, seed, args.quick, extra, depth_init, args.retry_failed) for seed in args.seeds]
    if args.report_only:
        if args.sweep_dir is None:
            parser.error("--report-only needs --sweep-dir")
    else:
        for command in commands:
            print(f"[study] training: {' '.join(command)}", flush=True)
            done = subprocess.run(command, cwd=REPO)
            # fusionvo.train records a failed job in its metrics.json and goes on; a non-zero exit here
            # means the sweep itself could not run (bad override, ...), so there is nothing to report.
            if done.returncode != 0 and not any(sweep_dir.glob("*/metrics.json")):
                print(f"[study] fusionvo.train exited with {done.returncode} and wrote no job: stopping",
                      file=sys.stderr)
                return done.returncode

    from fusionvo.report import make_report

    make_report(sweep_dir)
    provenance = {
        "name": name,
        "commands": commands if not args.report_only else None,
        "sweep_dir": str(sweep_dir),
        "seeds": args.seeds,
        "quick": args.quick,
        "commit": commit,
        "date": stamp,
        "depth_start": depth_start,
    }
    written = publish(sweep_dir, results_dir, provenance)
    print(f"[study] published {len(written)} files to {results_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
