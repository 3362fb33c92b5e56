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

Job records: while a study runs (and when it ends), every finished job's record (metrics.json, its
configs, trajectories; no checkpoints) is copied to ``experiments/results/<name>/jobs/<job>/``, which
is committed with the report. ``--resume`` on another checkout or machine copies those records back into
a sweep folder first, so a study spread over several sessions only trains what no session finished.

Resume: every job runs with ``skip_completed=true``, so a study run again on the same sweep folder
(``--resume``: the latest one of ``--name``, or ``--sweep-dir``) keeps each job whose run directory holds
a ``metrics.json`` of the same composed config (its ``config_hash``) and trains the others. With
``resume_interrupted=true`` the job that was in flight goes on from its last ``checkpoints/last.ckpt``
(written every ``callbacks.last_checkpoint.every_n_train_steps``) rather than from step 0, and so does
an interrupted depth start: a killed study loses at most the steps since those checkpoints, on the
machine that holds the sweep folder. A failed job stays failed unless ``--retry-failed``.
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
from typing import Any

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
    "callbacks.image_panels=null",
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
    retry_failed: bool = False, pose_start: bool = False,
) -> list[str]:
    """The ``fusionvo.train`` multirun of one seed of the study (finished jobs are kept, not retrained).

    One multirun per seed, all in ``sweep_dir`` (jobs ``seed<S>-<n>``): a study stopped part-way has
    every variant of its first seeds rather than every seed of its first variants. ``pose_start``: the
    pose nets' trunks start from the depth start's RGB pose net too (``model.pose_init``). An override
    in ``extra`` of a key set here (``model.depth_frozen_steps=400``) takes precedence.
    """
    return [
        sys.executable, "-m", "fusionvo.train", "-m", "experiment=fusion_study",
        f"hydra.sweep.dir={sweep_dir}", f"seed={seed}", f"hydra.sweep.subdir=seed{seed}-${{hydra.job.num}}",
        "skip_completed=true", f"skip_failed={'false' if retry_failed else 'true'}", "resume_interrupted=true",
        *(QUICK_OVERRIDES if quick else ()),
        *([f"model.depth_init={depth_init}", f"model.depth_frozen_steps={DEPTH_START_FROZEN_STEPS}"]
          if depth_init is not None else []),
        *([f"model.pose_init={depth_init}"] if pose_start and depth_init is not None else []),
        *extra,  # last: Hydra keeps the last value of a key, so the user's own (e.g. a longer freeze) wins
    ]


# Overrides that pick or tune the pose-net variant under study: the depth start is the depth net with the
# RGB pose net (experiment=depth_pretrain) whatever the rows, so these never reach it.
STUDY_ROW_KEYS = ("variant", "fusion", "experiment_name", "hydra", "model.pose_init")


def parsed_overrides(extra: Sequence[str]) -> list[tuple[str, Any]]:
    """``(key, Hydra Override)`` of each extra override, the key without its ``+``/``~`` prefix."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    return [(override.key_or_group.removeprefix("+").removeprefix("~"), override)
            for override in (parser.parse_override(text) for text in extra)]


def depth_start_overrides(extra: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split the study's extra overrides into those the depth start takes and those it leaves out.

    Left out: the row keys (``STUDY_ROW_KEYS`` and below) and every sweep (``a=1,2``, ``range(...)``):
    one start is shared by all jobs of a sweep, so it is trained from the unswept config.
    """
    kept, left_out = [], []
    for text, (key, override) in zip(extra, parsed_overrides(extra)):
        row_key = any(key == root or key.startswith(f"{root}.") or key.startswith(f"{root}/") for root in STUDY_ROW_KEYS)
        (left_out if row_key or override.is_sweep_override() else kept).append(text)
    return kept, left_out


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

    kept, left_out = depth_start_overrides(extra)
    if left_out:
        print(f"[study] depth start: the study's row and sweep overrides are not applied to it: {' '.join(left_out)}",
              flush=True)
    ckpt, record = ensure_depth_start([*(QUICK_OVERRIDES if quick else ()), *kept], root_dir=REPO)
    summary = {key: record.get(key) for key in ("checkpoint", "fingerprint", "depth_weights_sha256", "reused",
                                                "wall_seconds", "test_depth")}
    summary["checkpoint"] = str(ckpt)
    print(f"[study] depth start: {ckpt} ({'reused' if record['reused'] else 'trained now'})", flush=True)
    return ckpt, {**summary, "source": "experiment=depth_pretrain"}


# What of a finished job travels with the repository: enough for the report and for a resume elsewhere
# (the config hash re-roots paths below the checkout), not the checkpoints.
JOB_RECORD_FILES = ("metrics.json", "config.yaml", ".hydra/config.yaml", ".hydra/overrides.yaml", ".hydra/hydra.yaml")
JOB_RECORD_DIRS = ("trajectories",)
ARCHIVE_EVERY_SECONDS = 60


def _finished(job: Path) -> bool:
    try:
        return json.loads((job / "metrics.json").read_text()).get("status") in ("ok", "failed")
    except (OSError, json.JSONDecodeError, AttributeError):
        return False


def archive_jobs(sweep_dir: Path, jobs_dir: Path) -> list[str]:
    """Copy the record of every finished job of ``sweep_dir`` not yet (or differently) in ``jobs_dir``.

    Returns:
        The names of the jobs copied now.
    """
    copied = []
    for job in finished_jobs(sweep_dir):
        target = jobs_dir / job.name
        if (target / "metrics.json").is_file() and \
                (target / "metrics.json").read_bytes() == (job / "metrics.json").read_bytes():
            continue
        if target.exists():
            shutil.rmtree(target)
        for name in JOB_RECORD_FILES:
            if (job / name).is_file():
                (target / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(job / name, target / name)
        for name in JOB_RECORD_DIRS:
            if (job / name).is_dir():
                shutil.copytree(job / name, target / name)
        copied.append(job.name)
    return copied


def restore_jobs(jobs_dir: Path, sweep_dir: Path) -> list[str]:
    """Copy the archived job records of ``jobs_dir`` into ``sweep_dir`` where it has no finished job of
    that name (``skip_completed`` then keeps each one whose config is the same).

    Returns:
        The names of the jobs restored.
    """
    restored = []
    for record in sorted(p for p in jobs_dir.glob("*") if p.is_dir() and _finished(p)) if jobs_dir.is_dir() else []:
        target = sweep_dir / record.name
        if _finished(target):
            continue
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(record, target)
        restored.append(record.name)
    return restored


def run_archiving(command: Sequence[str], sweep_dir: Path, jobs_dir: Path) -> int:
    """Run ``command`` and archive each job of ``sweep_dir`` as it finishes (a cut-off session keeps them)."""
    proc = subprocess.Popen(command, cwd=REPO)
    while True:
        try:
            returncode = proc.wait(timeout=ARCHIVE_EVERY_SECONDS)
        except subprocess.TimeoutExpired:
            returncode = None
        for job in archive_jobs(sweep_dir, jobs_dir):
            print(f"[study] job record kept: {jobs_dir / job}", flush=True)
        if returncode is not None:
            return returncode


def finished_jobs(sweep_dir: Path) -> list[Path]:
    """The job folders of ``sweep_dir`` with a complete metrics.json (ok or failed), by name."""
    return sorted(p for p in sweep_dir.glob("*") if p.is_dir() and _finished(p))  # none before the sweep exists


def jobs_starts_and_seeds(sweep_dir: Path) -> tuple[dict | None, list[int]]:
    """What the finished jobs of ``sweep_dir`` hold (a ``--report-only`` study): the ``model.depth_init``
    checkpoints they name (None: fresh depth nets) and their seeds."""
    records = [json.loads((job / "metrics.json").read_text()) for job in finished_jobs(sweep_dir)]
    named = sorted({r.get("depth_init") for r in records if r.get("depth_init")})
    seeds = sorted({r.get("seed") for r in records if isinstance(r.get("seed"), int)})
    return ({"source": "the jobs' model.depth_init", "checkpoints": named} if named else None), seeds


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
    if results_dir.exists():  # one study: everything of the previous report goes, its job records stay
        for old in results_dir.iterdir():
            if old.name != "jobs":
                shutil.rmtree(old) if old.is_dir() else old.unlink()
    results_dir.mkdir(parents=True, exist_ok=True)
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
    parser.add_argument("--archive-only", action="store_true",
                        help="copy the finished jobs' records of --sweep-dir (default: the latest study) to "
                             "experiments/results/<name>/jobs/ and stop")
    parser.add_argument("--dry-run", action="store_true", help="print the training command and stop")
    parser.add_argument("--depth-start", default="auto",
                        help="auto: the cached experiment=depth_pretrain checkpoint (trained if missing); "
                             "none: fresh depth nets; or a checkpoint path (default auto)")
    parser.add_argument("--pose-start", action="store_true",
                        help="start every pose net's trunks from the depth start's RGB pose net too "
                             "(model.pose_init; the depth start's fusion=rgb pose net)")
    args = parser.parse_args(argv)
    if args.pose_start and args.depth_start == "none":
        parser.error("--pose-start starts the pose nets from the depth start: not with --depth-start none")
    # the start that study.json records must be the one the jobs get: its keys come from the flags only
    override_keys = {key for key, _ in parsed_overrides(extra)}
    if "model.depth_init" in override_keys and args.depth_start != "none":
        parser.error("model.depth_init after --: give the start as --depth-start PATH "
                     f"(--depth-start {args.depth_start} sets model.depth_init for every job)")
    if "model.pose_init" in override_keys and args.pose_start:
        parser.error("model.pose_init after -- and --pose-start both set the pose start: give one")

    name = args.name or ("fusion_study_quick" if args.quick else "fusion_study")
    stamp = dt.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    results_dir = (args.results_dir or RESULTS / name).resolve()
    jobs_dir = results_dir / "jobs"
    if args.archive_only:
        sweep = args.sweep_dir or latest_sweep(name)
        if sweep is None:
            parser.error(f"--archive-only: no study under {SWEEPS / name}; give --sweep-dir")
        copied = archive_jobs(sweep.resolve(), jobs_dir)
        print(f"[study] {len(copied)} job record(s) copied from {sweep} to {jobs_dir}")
        return 0
    if args.resume and args.sweep_dir is None:
        args.sweep_dir = latest_sweep(name)
        if args.sweep_dir is None and not any(jobs_dir.glob("*/metrics.json")):
            parser.error(f"--resume: no earlier study under {SWEEPS / name} nor job records in {jobs_dir}")
        print(f"[study] resuming {args.sweep_dir or f'the job records of {jobs_dir}'}", flush=True)
    sweep_dir = (args.sweep_dir or SWEEPS / name / stamp).resolve()
    if args.resume:
        restored = restore_jobs(jobs_dir, sweep_dir)
        print(f"[study] {len(restored)} finished job(s) restored from {jobs_dir}", flush=True)
    commit = git_commit()  # before training: a long study may outlive the checkout's HEAD
    if args.dry_run:
        # The start's path is known only once it is cached or trained: shown as a placeholder.
        start = {"none": None, "auto": Path("<depth start>")}.get(args.depth_start, Path(args.depth_start))
        for seed in args.seeds:
            print(" ".join(train_command(sweep_dir, seed, args.quick, extra, start, args.retry_failed,
                                         args.pose_start)))
        return 0
    depth_init, depth_start = (None, None) if args.report_only else resolve_depth_start(
        args.depth_start, args.quick, extra)
    commands = [train_command(sweep_dir, seed, args.quick, extra, depth_init, args.retry_failed, args.pose_start)
                for seed in args.seeds]
    if args.report_only:
        if args.sweep_dir is None:
            parser.error("--report-only needs --sweep-dir")
    else:
        for command in commands:
            print(f"[study] training: {' '.join(command)}", flush=True)
            returncode = run_archiving(command, sweep_dir, jobs_dir)
            # fusionvo.train records a failed job in its metrics.json and goes on; a non-zero exit here
            # means the sweep itself could not run (bad override, ...), so there is nothing to report.
            if returncode != 0 and not any(sweep_dir.glob("*/metrics.json")):
                print(f"[study] fusionvo.train exited with {returncode} and wrote no job: stopping", file=sys.stderr)
                return returncode

    from fusionvo.report import make_report

    archive_jobs(sweep_dir, jobs_dir)
    make_report(sweep_dir)
    seeds = args.seeds
    if args.report_only:  # nothing resolved or trained here: say what the jobs themselves hold
        depth_start, seeds = jobs_starts_and_seeds(sweep_dir)
    provenance = {
        "name": name,
        "commands": commands if not args.report_only else None,
        "sweep_dir": str(sweep_dir),
        "seeds": seeds,
        "quick": args.quick,
        "commit": commit,
        "date": stamp,
        "depth_start": depth_start,
        "pose_start": args.pose_start or None,  # the pose trunks started from the depth start's rgb pose net
        "finished_jobs": [job.name for job in finished_jobs(sweep_dir)],
    }
    written = publish(sweep_dir, results_dir, provenance)
    print(f"[study] published {len(written)} files to {results_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
