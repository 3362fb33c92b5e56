"""A controlled study job against a joint one: the same row and seed from the same start, one after the other.

Both jobs are composed by the study itself (``fusionvo.study.commands.jobs``, ``study.design=controlled`` and
``study.design=joint``), so each runs exactly what ``make study`` would, and they run back to back on one
machine so that their ratio is free of the machine's speed. Each job's ``data_seconds`` (data checks, frame
cache, the controlled design's disparity cache) and ``train_seconds`` (the optimiser steps and validations)
come from its ``metrics.json``; the figures printed are those and their ratios, controlled / joint.

    python benchmarks/study_job_time.py --start data/depth_start/<fingerprint>/depth_start_<sha>.ckpt
    python benchmarks/study_job_time.py --start CKPT --row rgb --steps 140 --json out.json   # shorter jobs

A shortened job (``--steps`` below 700) measures less than a study job: in the joint design the depth net
is held for the first ``study.depth_frozen_steps`` (200), so a short joint job trains its depth net
for fewer of its steps.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def job_command(design: str, row: str, seed: int, start: Path, run_dir: Path, steps: int | None) -> list[str]:
    """``python -m fusionvo.train`` of the study's job ``row``/``seed`` in ``design``, into ``run_dir``."""
    sys.path.insert(0, str(REPO / "src"))
    from fusionvo.study.commands import job_command as study_job_command
    from fusionvo.study.commands import jobs
    from fusionvo.study.spec import load_study

    study, _, _ = load_study([f"study.design={design}", f"study.rows=[{row}]", f"study.seeds=[{seed}]",
                              "study.start.seeds=[0]"])
    job = jobs(study, start)[0]
    extra = [f"trainer.max_steps={steps}"] if steps else []
    return study_job_command(job, run_dir, sys.executable, [*extra, "callbacks.progress_bar=null"])


def run_job(command: list[str], run_dir: Path) -> dict:
    started = time.perf_counter()
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - started
    metrics_path = run_dir / "metrics.json"
    if done.returncode != 0 or not metrics_path.is_file():
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        raise SystemExit(f"error: {' '.join(command[2:5])} ... exited with {done.returncode}: {tail[0]}")
    metrics = json.loads(metrics_path.read_text())
    return {"wall_seconds": wall, "train_seconds": metrics.get("train_seconds"),
            "data_seconds": metrics.get("data_seconds"), "steps": metrics.get("train_steps"),
            "test_t_rel": (metrics.get("test") or {}).get("average", {}).get("t_rel"),
            "cpu_isa": (metrics.get("provenance") or {}).get("hardware", {}).get("cpu_isa")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--start", type=Path, required=True, help="a shared start's checkpoint")
    parser.add_argument("--row", default="mlf", help="the study row (conf/variant/ option)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=None, help="shorter jobs (default: the study's 700)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    if not args.start.is_file():
        print(f"error: --start {args.start}: no such checkpoint file", file=sys.stderr)
        return 2
    figures: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="study_job_time_") as folder:
        for design in ("controlled", "joint"):
            run_dir = Path(folder) / design
            print(f"[{design}] training {args.row} seed {args.seed} ...", flush=True)
            figures[design] = run_job(job_command(design, args.row, args.seed, args.start.resolve(), run_dir,
                                                  args.steps), run_dir)
    c, j = figures["controlled"], figures["joint"]
    print(f"{'':>10}  {'train s':>9}  {'data s':>8}  {'wall s':>8}  {'steps':>5}  {'test t_rel':>10}")
    for design, f in figures.items():
        print(f"{design:>10}  {f['train_seconds']:9.1f}  {f['data_seconds'] or 0:8.1f}  {f['wall_seconds']:8.1f}  "
              f"{f['steps']:>5}  {f['test_t_rel']:10.2f}")
    ratios = {key: c[key] / j[key] for key in ("train_seconds", "wall_seconds") if c[key] and j[key]}
    print("controlled / joint: " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()) + f" ({c['cpu_isa']})")
    if args.json:
        args.json.write_text(json.dumps({"row": args.row, "seed": args.seed, "jobs": figures, "ratios": ratios},
                                        indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
