"""Wall time of the full KITTI odometry evaluation (no plots) of SC-SfMLearner's trajectories 00-10.

    python benchmarks/eval_speed.py [--repeats 5] [--reference DIR]

"Full evaluation" = read the 11 prediction and 11 ground-truth files, 7-DoF alignment, t_rel /
r_rel over all sub-sequences, ATE, RPE, per-length errors. With ``--reference DIR`` (a checkout of
the common Python KITTI odometry evaluation tool, holding ``kitti_odometry.py``) the same work is
timed with that tool in this process (its plot methods switched off) and the speed-up printed.
Target: >= 10x that tool, i.e. <= 0.2 s on the reference 2-core box where the tool takes ~2.1 s.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fusionvo.evaluate import evaluate_predictions
from fusionvo.metrics import kitti_odometry_metrics
from fusionvo.trajectory import load_kitti_poses

# the KITTI ground truth and SC-SfMLearner's published trajectories that the tests use too
KITTI = Path(__file__).resolve().parents[1] / "tests" / "data" / "kitti_odometry"
PRED_DIR = KITTI / "reference_trajectories" / "SC-SfMLearner"
GT_DIR = KITTI / "poses"
SEQS = [f"{i:02d}" for i in range(11)]
TARGET_S = 0.2


def time_fusionvo(repeats: int) -> list[float]:
    """Seconds per full evaluation through the public entry point (reading files included)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        evaluate_predictions(PRED_DIR, GT_DIR, seqs=SEQS, alignment="7dof", plots=False, write=False)
        times.append(time.perf_counter() - start)
    return times


def time_split() -> tuple[float, float]:
    """Seconds spent reading the files and computing the metrics, separately."""
    start = time.perf_counter()
    data = [(load_kitti_poses(PRED_DIR / f"{s}.txt"), load_kitti_poses(GT_DIR / f"{s}.txt")[0]) for s in SEQS]
    loaded = time.perf_counter()
    for (pred, ids), gt in data:
        kitti_odometry_metrics(pred, gt, "7dof", ids)
    return loaded - start, time.perf_counter() - loaded


def time_reference(reference_dir: Path, repeats: int) -> list[float]:
    """Seconds per evaluation with the reference tool's ``KittiEvalOdom.eval`` (plots disabled)."""
    if not (reference_dir / "kitti_odometry.py").is_file():
        raise FileNotFoundError(f"--reference {reference_dir}: no kitti_odometry.py in it")
    sys.path.insert(0, str(reference_dir))
    tool = importlib.import_module("kitti_odometry")
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        result_dir = Path(tmp) / "result"
        result_dir.mkdir()
        for s in SEQS:  # it writes result.txt and errors/ next to the predictions
            shutil.copy(PRED_DIR / f"{s}.txt", result_dir / f"{s}.txt")
        for _ in range(repeats):
            evaluator = tool.KittiEvalOdom()
            evaluator.plot_trajectory = lambda *args, **kwargs: None
            evaluator.plot_error = lambda *args, **kwargs: None
            start = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):
                evaluator.eval(str(GT_DIR), str(result_dir), alignment="7dof", seqs=list(range(11)))
            times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of each (best and median printed)")
    parser.add_argument(
        "--reference", type=Path, default=None, help="folder holding the tool's kitti_odometry.py"
    )
    args = parser.parse_args()

    time_fusionvo(1)  # warm-up: first-call costs (imports, page cache)
    ours = time_fusionvo(args.repeats)
    load_s, metrics_s = time_split()
    best = min(ours)
    print(
        f"frames: {sum(len(load_kitti_poses(GT_DIR / f'{s}.txt')[0]) for s in SEQS)} in {len(SEQS)} sequences"
    )
    print(
        f"fusionvo full evaluation: best {best:.3f} s, median {statistics.median(ours):.3f} s over {args.repeats} "
        f"runs (reading files {load_s:.3f} s + metrics {metrics_s:.3f} s); target <= {TARGET_S} s: "
        f"{'met' if best <= TARGET_S else 'NOT met'}"
    )
    if args.reference is not None:
        ref = time_reference(args.reference, max(1, min(args.repeats, 2)))
        print(f"reference tool: best {min(ref):.3f} s over {len(ref)} runs")
        print(f"speed-up: {min(ref) / best:.1f}x (target >= 10x)")
    else:
        print("reference tool not given (--reference DIR): it takes ~2.1 s on the reference box")


if __name__ == "__main__":
    main()
