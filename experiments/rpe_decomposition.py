"""Where a run's per-frame translation error (RPE t) comes from: step length or step direction.

For each job of a study (its ``trajectories/NN.txt``) and for constant straight motion, evaluated like
the run's metrics (7-DoF alignment per sequence), each consecutive pair's relative motion ``P_t`` is
split against the ground truth's ``G_t``:

- ``rpe_t``: the metric, ``|| trans(G_t^-1 P_t) ||`` (equals metrics.json's ``rpe_trans``);
- ``speed_err``: ``| |t_P| - |t_G| |``, the step-length error alone (m);
- ``rpe_t_true_speed``: ``rpe_t`` after each predicted step is rescaled to the true step length: what
  is left is the direction (and rotation) error;
- ``speed_cv``: the spread of ``|t_P| / |t_G|`` (std / mean): the frame-to-frame scale fluctuation that
  a single 7-DoF scale per sequence cannot remove;
- ``speed_corr``: the correlation of ``|t_P|`` with ``|t_G|`` within a sequence: 1 for a net whose step
  follows the car's speed, 0 for one whose step does not (undefined for straight motion's constant step);
- ``err_lag1``: the lag-1 autocorrelation of the step-length error ``|t_P| - |t_G|`` within a sequence:
  near 0 for frame-to-frame jitter, near 1 for a scale that wanders slowly over the sequence.

Both are means over the sequences, weighted by their pairs.

With ``--conditions-dir`` (the set's ``sequences/``, holding ``NN/conditions.json``) a second table gives
the mean and CV of the step-length ratio per camera condition (pairs by the pair rule of
:mod:`fusionvo.metrics.conditions`): a mean below 1 is a step the net shortens there.

Usage::

    python experiments/rpe_decomposition.py experiments/results/fusion_study_joint/jobs [RUN_DIR ...] \
        --gt-dir data/synthetic_96x320/poses [--conditions-dir data/synthetic_96x320/sequences] \
        [--out experiments/results/rpe_decomposition_cpu.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from fusionvo.metrics import kitti_odometry_metrics
from fusionvo.metrics.conditions import (
    CONDITIONS,
    load_frame_conditions,
    pair_conditions,
    spread_by_condition,
)
from fusionvo.trajectory import invert_affine, load_kitti_poses, relative_poses
from fusionvo.utils.run_files import straight_motion_trajectory

COLUMNS = ("rpe_t", "speed_err", "rpe_t_true_speed", "speed_cv", "speed_corr", "err_lag1")


def decompose(pred: np.ndarray, gt: np.ndarray, frame_ids: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per consecutive pair: the RPE translation, its step-length part and what is left without it.

    Args:
        pred: ``(N, 4, 4)`` predicted camera-to-world poses (any scale and frame).
        gt: ``(M, 4, 4)`` the sequence's ground truth.
        frame_ids: ``(N,)`` ground-truth frame of each prediction (``None``: every frame).

    Returns:
        ``{"rpe_t", "speed_err", "rpe_t_true_speed", "ratio", "step", "true_step", "frame"}``, each
        ``(K,)`` over the pairs (t, t+1); ``step`` / ``true_step`` the aligned and the true step length (m);
        ``frame`` is t, the pair's first ground-truth frame.
    """
    result = kitti_odometry_metrics(pred, gt, alignment="7dof", frame_ids=frame_ids)
    pair = np.flatnonzero(np.diff(result.frame_ids) == 1)
    p_rel = relative_poses(result.aligned)[pair]
    g_rel = relative_poses(result.gt)[pair]
    p_len = np.linalg.norm(p_rel[:, :3, 3], axis=1)
    g_len = np.linalg.norm(g_rel[:, :3, 3], axis=1)
    rescaled = p_rel.copy()
    rescaled[:, :3, 3] *= (g_len / np.maximum(p_len, 1e-12))[:, None]
    rpe_t = np.linalg.norm((invert_affine(g_rel) @ p_rel)[:, :3, 3], axis=1)
    true_speed = np.linalg.norm((invert_affine(g_rel) @ rescaled)[:, :3, 3], axis=1)
    np.testing.assert_allclose(rpe_t.mean(), result.rpe_trans, rtol=1e-9, atol=1e-9)  # the metric, recomputed
    return {"rpe_t": rpe_t, "speed_err": np.abs(p_len - g_len), "rpe_t_true_speed": true_speed,
            "ratio": p_len / np.maximum(g_len, 1e-12), "step": p_len, "true_step": g_len,
            "frame": result.frame_ids[pair]}


def _correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson's r of two ``(K,)`` series; NaN where either is constant or K < 3."""
    if len(x) < 3 or np.ptp(x) < 1e-12 or np.ptp(y) < 1e-12:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def _weighted_mean(values: list[float], weights: list[int]) -> float:
    kept = [(v, w) for v, w in zip(values, weights) if np.isfinite(v)]
    if not kept:
        return float("nan")
    return float(sum(v * w for v, w in kept) / sum(w for _, w in kept))


def summarise(parts: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Pair-weighted means over the sequences (as the metrics average RPE), and the ratio's spread."""
    cat = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    pairs = [len(p["step"]) for p in parts]
    corr = [_correlation(p["step"], p["true_step"]) for p in parts]
    error = [p["step"] - p["true_step"] for p in parts]
    lag1 = [_correlation(e[:-1], e[1:]) for e in error]
    return {"rpe_t": float(cat["rpe_t"].mean()), "speed_err": float(cat["speed_err"].mean()),
            "rpe_t_true_speed": float(cat["rpe_t_true_speed"].mean()),
            "speed_cv": float(cat["ratio"].std() / cat["ratio"].mean()),
            "speed_corr": _weighted_mean(corr, pairs), "err_lag1": _weighted_mean(lag1, pairs)}


def condition_table(runs: list[tuple[str, list[dict[str, np.ndarray]], list[np.ndarray]]]) -> str:
    """Markdown: per run, the step-length ratio's mean and CV in each condition."""
    found = [(name, spread_by_condition(np.concatenate([p["ratio"] for p in parts]), np.concatenate(labels)))
             for name, parts, labels in runs]
    kinds = [k for k in CONDITIONS if any(k in cells for _, cells in found)]
    lines = ["| job | " + " | ".join(f"ratio mean / CV, {k}" for k in kinds) + " |",
             "|---|" + "---:|" * len(kinds)]
    for name, cells in found:
        lines.append(f"| {name} | " + " | ".join(
            f"{cells[k][0]:.2f} / {cells[k][1]:.2f}" if k in cells else "—" for k in kinds) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("jobs", type=Path, nargs="+",
                        help="run directories, or folders of them (each with metrics.json, trajectories/)")
    parser.add_argument("--gt-dir", type=Path, required=True, help="folder of ground-truth NN.txt")
    parser.add_argument("--conditions-dir", type=Path,
                        help="the set's sequences/ folder (NN/conditions.json): the step-length ratio per condition")
    parser.add_argument("--out", type=Path, help="also write the table(s) to this Markdown file")
    args = parser.parse_args(argv)
    jobs: list[Path] = []
    for folder in args.jobs:
        if (folder / "metrics.json").is_file():  # one run directory
            jobs.append(folder)
        elif folder.is_dir():
            jobs += sorted((p for p in folder.iterdir() if (p / "metrics.json").is_file()),
                           key=lambda p: (p.name.rsplit("-", 1)[0], p.name.rsplit("-", 1)[-1].zfill(4)))
    if not jobs:
        print(f"{' '.join(map(str, args.jobs))}: no run directory with a metrics.json", file=sys.stderr)
        return 2
    rows: list[tuple[str, dict[str, float]]] = []
    straight: list[dict[str, np.ndarray]] = []
    by_condition: list[tuple[str, list[dict[str, np.ndarray]], list[np.ndarray]]] = []
    straight_labels: list[np.ndarray] = []
    for job in jobs:
        meta = json.loads((job / "metrics.json").read_text())
        parts, labels = [], []
        for traj in sorted((job / "trajectories").glob("*.txt")):
            gt_file = args.gt_dir / traj.name
            if not gt_file.is_file():
                print(f"{gt_file}: no ground truth for {traj}", file=sys.stderr)
                return 2
            try:
                gt, _ = load_kitti_poses(gt_file)
                pred, ids = load_kitti_poses(traj)
                parts.append(decompose(pred, gt, ids))
                frames = load_frame_conditions(args.conditions_dir / traj.stem / "conditions.json", len(gt)) \
                    if args.conditions_dir else np.full(len(gt), CONDITIONS[0], dtype=object)
                labels.append(pair_conditions(parts[-1]["frame"], frames))
            except ValueError as error:  # a malformed file: its name and line, no traceback
                print(f"{traj}: {error}", file=sys.stderr)
                return 2
            if job == jobs[0]:
                straight.append(decompose(straight_motion_trajectory(gt), gt))
                straight_labels.append(pair_conditions(straight[-1]["frame"], frames))
        name = f"{job.name} {meta.get('variant') or meta.get('fusion')}"
        rows.append((name, summarise(parts)))
        by_condition.append((name, parts, labels))
    rows.append(("straight motion", summarise(straight)))
    by_condition.append(("straight motion", straight, straight_labels))
    lines = ["| job | RPE t (m) | step-length error (m) | RPE t at the true step length (m) | step-length ratio CV "
             "| corr. of step with true step | lag-1 autocorr. of step error |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {name} | " + " | ".join("—" if np.isnan(row[c]) else f"{row[c]:.3f}" for c in COLUMNS) + " |"
              for name, row in rows]
    table = "\n".join(lines)
    if args.conditions_dir:
        table += "\n\n" + condition_table(by_condition)
    print(table)
    if args.out:
        args.out.write_text(table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
