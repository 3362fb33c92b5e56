"""Run a study: the shared start, one ``fusionvo.train`` multirun per seed, the report, the published folder.

Steps: (0) the shared start (``study.start``): the cached pretraining of :mod:`fusionvo.study.start`, a
given checkpoint, or none; (1) per seed ``python -m fusionvo.train -m ...`` into the sweep folder
(:func:`fusionvo.study.commands.multirun_command`), each finished job's record copied to
``<results>/jobs/`` as it ends, with its held-out test (``study.test.heldout``); (2) ``fusionvo.report``
of the sweep; (3) ``report.md``, ``report.csv``, ``plots/`` and ``study.json`` (the command, the study,
the sweep folder relative to the checkout, the commit and code digest of the report and of the jobs, the
date) published to ``<results>/``.

Every job runs with ``skip_completed=true`` and ``resume_interrupted=true``: a study run again on its
sweep folder keeps each finished job of the same config hash, and the job (or start) that was in flight
goes on from its ``checkpoints/last.ckpt``. A failed job stays failed unless ``retry_failed=true``.
"""

from __future__ import annotations

import datetime as dt
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from fusionvo.heldout import HELDOUT_FILE
from fusionvo.study.checkout import WORKTREES, Code, checkout_root, study_code
from fusionvo.study.commands import check_rows, depth_start_overrides, jobs, seed_commands
from fusionvo.study.records import (
    STARTS_DIR,
    archive_jobs,
    finished_jobs,
    jobs_starts_and_seeds,
    jobs_training_code,
    keep_start_record,
    latest_sweep,
    restore_jobs,
    restore_start_records,
)
from fusionvo.study.spec import Options, Study
from fusionvo.study.start import ensure_depth_start
from fusionvo.utils.atomic import atomic_path, atomic_write_text

ARCHIVE_EVERY_SECONDS = 60
START_PLACEHOLDER = "<depth start>"  # a dry run's start: its path is known once it is cached or trained
KEPT_RECORDS = ("jobs", STARTS_DIR, "reproduction")  # what a new report of the study leaves in its folder
START_RECORD_KEYS = ("checkpoint", "fingerprint", "depth_weights_sha256", "code_digest", "reused", "wall_seconds",
                     "test_depth")


def portable(value: Any, root: Path) -> Any:
    """``value`` with paths below ``root`` made relative and this interpreter named ``python``."""
    if isinstance(value, dict):
        return {k: portable(v, root) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [portable(v, root) for v in value]
    if isinstance(value, Path):
        value = str(value)
    if isinstance(value, str):
        if value == sys.executable:
            return "python"
        return "." if value == str(root) else value.replace(f"{root}/", "")
    return value


def start_in_worktree(code: Code, overrides: Sequence[str], root: Path, experiment: str) -> tuple[Path, dict]:
    """The shared start as the worktree's own code makes it (its configs, fingerprint and training)."""
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "start.json"
        done = subprocess.run([sys.executable, "-m", "fusionvo.study.start", str(out), str(root), experiment,
                               *overrides], cwd=root, env=code.env())
        if done.returncode != 0 or not out.is_file():
            raise RuntimeError(f"the shared start of study.commit={code.commit} failed (exit {done.returncode})")
        result = json.loads(out.read_text())
    return Path(result["checkpoint"]), result["record"]


def resolve_start(study: Study, root: Path, code: Code, start_seed: int | None = None) -> tuple[Path | None, dict | None]:
    """The start the jobs of ``start_seed`` get (``study.start``; None: the only start) and what
    study.json records of it."""
    if not study.start_use:
        return None, None
    if study.start_checkpoint is not None:
        path = (root / study.start_checkpoint).resolve()
        if not path.is_file():
            raise FileNotFoundError(f"study.start.checkpoint={study.start_checkpoint}: no such checkpoint file")
        return path, {"checkpoint": str(path), "source": "given"}
    kept, left_out = depth_start_overrides(study.overrides)
    if left_out:
        print(f"[study] depth start: the study's row and sweep overrides are not applied to it: {' '.join(left_out)}",
              flush=True)
    seed = study.start_seeds[0] if start_seed is None else start_seed
    kept = [*kept, f"seed={seed}"]
    if code.worktree:
        ckpt, record = start_in_worktree(code, kept, root, study.start_experiment)
    else:
        ckpt, record = ensure_depth_start(kept, root_dir=root, experiment=study.start_experiment)
    summary = {key: record.get(key) for key in START_RECORD_KEYS}
    summary["checkpoint"] = str(ckpt)
    print(f"[study] depth start of seed {seed}: {ckpt} ({'reused' if record['reused'] else 'trained now'})",
          flush=True)
    return ckpt, {**summary, "seed": seed, "job_seeds": study.seeds_of_start(seed),
                  "source": f"experiment={study.start_experiment} seed={seed}"}


def run_archiving(command: Sequence[str], sweep_dir: Path, jobs_dir: Path, cwd: Path,
                  env: dict[str, str] | None = None, on_kept: Callable[[list[str]], Any] | None = None,
                  every: float = ARCHIVE_EVERY_SECONDS) -> int:
    """Run ``command`` and archive each job of ``sweep_dir`` as it finishes (a study stopped part-way keeps them).

    ``on_kept(names)``: called with the jobs archived at each look (every ``every`` s) while ``command`` goes on,
    e.g. their held-out tests, so a job's record never waits for the rest of its multirun.
    """
    proc = subprocess.Popen(list(command), cwd=cwd, env=env)
    while True:
        try:
            returncode = proc.wait(timeout=every)
        except subprocess.TimeoutExpired:
            returncode = None
        kept = archive_jobs(sweep_dir, jobs_dir, cwd)
        for job in kept:
            print(f"[study] job record kept: {jobs_dir / job}", flush=True)
        if kept and on_kept is not None:
            on_kept(kept)
        if returncode is not None:
            return returncode


def heldout_command(job: Path, data: str, python: str = "python", overrides: Sequence[str] = ()) -> list[str]:
    """``fusionvo.heldout`` of a job's saved checkpoint (``checkpoints/best.ckpt``) into the job folder."""
    return [python, "-m", "fusionvo.heldout", f"ckpt={job / 'checkpoints' / 'best.ckpt'}", f"out_dir={job}",
            f"data={data}", "progress=false", *overrides]


def test_heldout(sweep_dir: Path, prefix: str, data: str, root: Path, env: dict[str, str] | None = None,
                 python: str = sys.executable, overrides: Sequence[str] = (), retry_here: bool = False) -> list[str]:
    """The held-out test of every finished job of ``sweep_dir`` named ``prefix*`` that has no ``heldout.json``
    yet: its ``checkpoints/best.ckpt`` on the drives of ``conf/data/<data>.yaml``, in the study's code
    (``env``).

    A job without that checkpoint (a failed one, or a record restored without its checkpoints) is named
    and left without; a failed evaluation is named and the study goes on. ``retry_here``: a job the study's
    code could not test is tried again in this checkout's code (study commits before the oracle's held-out
    test refuse the oracle rows; the other rows' figures are the same in both, study_controlled_cpu.md).

    Returns:
        The names of the jobs tested now.
    """
    tested = []
    for job in finished_jobs(sweep_dir):
        if not job.name.startswith(prefix) or (job / HELDOUT_FILE).is_file():
            continue
        if json.loads((job / "metrics.json").read_text()).get("status") != "ok":
            continue
        if not (job / "checkpoints" / "best.ckpt").is_file():
            print(f"[study] {job.name}: no checkpoints/best.ckpt here: no held-out test", flush=True)
            continue
        print(f"[study] {job.name}: held-out test", flush=True)
        done = subprocess.run(heldout_command(job, data, python, overrides), cwd=root, env=env)
        if done.returncode != 0 and retry_here and env is not None:
            print(f"[study] {job.name}: the study's code exited with {done.returncode}; again in this checkout's "
                  "code", flush=True)
            done = subprocess.run(heldout_command(job, data, python, overrides), cwd=root)
        if done.returncode == 0 and (job / HELDOUT_FILE).is_file():
            tested.append(job.name)
        else:
            print(f"[study] {job.name}: the held-out test exited with {done.returncode}", file=sys.stderr, flush=True)
    return tested


def _copy_file(source: Path, target: Path) -> Path:
    with atomic_path(target) as tmp:
        shutil.copy2(source, tmp)
    return target


def publish(sweep_dir: Path, results_dir: Path, provenance: dict) -> list[Path]:
    """Copy the report of ``sweep_dir`` (report.md, report.csv, plots/) into ``results_dir``, with study.json.

    The previous report in ``results_dir`` is replaced (its ``jobs/``, ``starts/`` and ``reproduction/``
    records stay), so the folder holds one study.

    Raises:
        FileNotFoundError: ``sweep_dir`` has no report.md (run ``fusionvo.report`` first).
    """
    sources = [sweep_dir / "report.md", sweep_dir / "report.csv"]
    missing = [p for p in sources if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{missing[0]} not found: run `python -m fusionvo.report {sweep_dir}` first")
    if results_dir.exists():
        for old in results_dir.iterdir():
            if old.name not in KEPT_RECORDS:
                shutil.rmtree(old) if old.is_dir() else old.unlink()
    results_dir.mkdir(parents=True, exist_ok=True)
    written = [_copy_file(p, results_dir / p.name) for p in sources]
    if (sweep_dir / "plots").is_dir():
        written += [_copy_file(p, results_dir / "plots" / p.name) for p in sorted((sweep_dir / "plots").glob("*.png"))]
    study = atomic_write_text(results_dir / "study.json", json.dumps(provenance, indent=2) + "\n")
    return [*written, study]


def _fail(message: str) -> None:
    raise ValueError(message)


def run(study: Study, options: Options, command: Sequence[str] = (), config: str = "default") -> int:
    """Run ``study`` as ``options`` say; ``command``: the study's command line, for study.json.

    Raises:
        ValueError / FileNotFoundError: a setting the study cannot run with (one line).
    """
    root = Path(options.root_dir).resolve() if options.root_dir else checkout_root()
    results_dir = Path(options.results_dir).resolve() if options.results_dir else root / "experiments" / "results" / study.name
    jobs_dir = results_dir / "jobs"
    sweeps = root / "logs" / "study" / study.name
    stamp = dt.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    sweep_dir = Path(options.sweep_dir).resolve() if options.sweep_dir else None
    if options.archive_only or options.report_only:
        sweep_dir = sweep_dir or latest_sweep(sweeps)
        if sweep_dir is None:
            _fail(f"{'archive_only' if options.archive_only else 'report_only'}: no study under {sweeps}; give sweep_dir")
    if options.archive_only:
        copied = archive_jobs(sweep_dir, jobs_dir, root)
        print(f"[study] {len(copied)} job record(s) copied from {sweep_dir} to {jobs_dir}")
        return 0
    if options.resume and sweep_dir is None:
        sweep_dir = latest_sweep(sweeps)
        if sweep_dir is None and not finished_jobs(jobs_dir):
            _fail(f"resume: no earlier study under {sweeps} nor job records in {jobs_dir}")
        print(f"[study] resuming {sweep_dir or f'the job records of {jobs_dir}'}", flush=True)
    sweep_dir = sweep_dir or sweeps / stamp
    if options.resume:
        restored = restore_jobs(jobs_dir, sweep_dir)
        print(f"[study] {len(restored)} finished job(s) restored from {jobs_dir}", flush=True)
    # the code is fixed before training: a long study may outlive the checkout's HEAD
    code = study_code(None if options.report_only else study.commit, under=root / WORKTREES)
    check_rows(study, code.conf_dir)
    env = code.env()
    python = sys.executable
    if options.dry_run:
        start = None if not study.start_use else study.start_checkpoint or START_PLACEHOLDER
        if study.start_use and study.start_checkpoint is None and len(study.start_seeds) > 1:
            start = {seed: f"<depth start of seed {seed}>" for seed in study.start_seeds}
        print(f"[study] {config}: code {code.root} at {code.commit or 'no commit'}; sweep {sweep_dir}")
        for seed in study.seeds:
            for train_command in seed_commands(study, seed, sweep_dir, start, options.retry_failed, python):
                print(" ".join(train_command))
        print("  " + ", ".join(f"{job.name}: {job.row}" for job in jobs(study, start, options.retry_failed)))
        if study.test_heldout:
            print(f"  then each job's checkpoint on the held-out drives: "
                  f"{' '.join(heldout_command(Path('<job>'), study.test_heldout, python, study.test_heldout_overrides))}")
        if options.reproduce:
            print(f"  reproduce={options.reproduce}: that job alone, trained again and compared with "
                  f"{results_dir / 'jobs' / str(options.reproduce)}")
        return 0
    if options.reproduce:
        from fusionvo.study.reproduce import reproduce

        return reproduce(study, str(options.reproduce), root, results_dir, code, resolve_start, python)
    commands: list[list[str]] | None = None
    starts: dict[int, tuple[Path | None, dict | None]] = {}

    def heldout_now(seed: int) -> Callable[[list[str]], Any] | None:
        """The held-out test of each job of ``seed`` as soon as it is archived (beside the next job's training):
        a study stopped before its seed ends keeps the tests of the jobs it finished."""
        if not study.test_heldout:
            return None

        def test(_: list[str]) -> None:
            if test_heldout(sweep_dir, f"seed{seed}-", study.test_heldout, root, env, python,
                            study.test_heldout_overrides, retry_here=code.worktree):
                archive_jobs(sweep_dir, jobs_dir, root)
        return test

    if options.report_only:  # nothing resolved or trained here: say what the jobs themselves hold
        depth_start, seeds = jobs_starts_and_seeds(sweep_dir)
    else:
        seeds = list(study.seeds)
        commands = []
        for seed in study.seeds:
            start_seed = study.start_seed(seed)
            if start_seed not in starts:  # each start is trained (or found) when its first seed is due
                starts[start_seed] = resolve_start(study, root, code, start_seed)
                if starts[start_seed][0] is not None:  # what the start cost and tested at, kept with the jobs
                    keep_start_record(starts[start_seed][0], results_dir / STARTS_DIR, root)
            depth_init = starts[start_seed][0]
            for train_command in seed_commands(study, seed, sweep_dir, depth_init, options.retry_failed, python):
                commands.append(train_command)
                print(f"[study] training: {' '.join(train_command)}", flush=True)
                returncode = run_archiving(train_command, sweep_dir, jobs_dir, root, env, heldout_now(seed))
                # a failed job is recorded in its metrics.json and the sweep goes on (exit 1 at its end);
                # a non-zero exit without any job record means the sweep itself could not run.
                if returncode != 0 and not any(sweep_dir.glob("*/metrics.json")):
                    print(f"[study] fusionvo.train exited with {returncode} and wrote no job: stopping",
                          file=sys.stderr)
                    return returncode
            if study.test_heldout:
                test_heldout(sweep_dir, f"seed{seed}-", study.test_heldout, root, env, python,
                             study.test_heldout_overrides, retry_here=code.worktree)
                archive_jobs(sweep_dir, jobs_dir, root)
        depth_start = [record for _, record in starts.values()] if study.start_use else None
        if depth_start is not None and len(depth_start) == 1:
            depth_start = depth_start[0]
    if study.test_heldout and options.report_only:
        test_heldout(sweep_dir, "", study.test_heldout, root, env, python, study.test_heldout_overrides,
                     retry_here=code.worktree)

    from fusionvo.report import make_report

    archive_jobs(sweep_dir, jobs_dir, root)
    restore_start_records(results_dir / STARTS_DIR, sweep_dir)  # the report counts a start from its kept record
    make_report(sweep_dir)
    provenance = {
        "name": study.name,
        "config": f"conf/study/{config}.yaml",
        "command": shlex.join(["python", "-m", "fusionvo.study", *command]),
        "study": study.as_config(),
        "commands": commands,
        "sweep_dir": sweep_dir,
        "seeds": seeds,
        "commit": code.commit,
        "dirty": code.dirty,
        "code_digest": code.digest(),
        "code_root": code.root if code.worktree else None,
        "date": stamp,
        "depth_start": depth_start,
        "start_seeds": list(study.start_seeds) if study.start_use else None,
        "test": {"protocol": study.test_protocol, "heldout": study.test_heldout},
        "design": study.design,
        "depth_frozen_steps": study.depth_frozen_steps if depth_start and study.design == "joint" else None,
        "pose_init": study.pose_init,
        "report_only": options.report_only,
        "finished_jobs": [job.name for job in finished_jobs(sweep_dir)],
        "jobs_trained_by": jobs_training_code(sweep_dir),  # commit and code_digest above: the code of this report
    }
    written = publish(sweep_dir, results_dir, portable(provenance, root))
    print(f"[study] published {len(written)} files to {results_dir}")
    return 0
