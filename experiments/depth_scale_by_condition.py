"""Does a run's step length follow its depth net's scale? The per-image depth scale by camera condition.

The photometric loss ties a snippet's translation to its depth's scale, and the evaluation fits one
scale per sequence (7-DoF odometry, median-scaled depth). So a depth net whose scale drifts from image
to image drags the step lengths with it. For each test image of a run this computes

    k_i = median(predicted depth) / median(true depth)      (valid pixels, true depth in (0, 80] m)

divided by the mean of k over the image's sequence: 1 is the sequence's scale, 0.5 a depth predicted
half as far as the rest of the sequence is. Per camera condition it prints the mean and CV of that ratio,
next to which `experiments/rpe_decomposition.py --conditions-dir` gives the same for the step lengths:
a step-length ratio that swings where the depth ratio does not is the pose net's error, not the depth's.
Also printed: the mean |log(k_{i+1} / k_i)|, the scale's change from one frame to the next.

Usage (a run directory with ``config.yaml`` and ``checkpoints/best.ckpt``, on data with depth)::

    python experiments/depth_scale_by_condition.py logs/<run> [logs/<run2> ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from fusionvo.checkpoint import load_model_checkpoint
from fusionvo.geometry import disp_to_depth
from fusionvo.metrics.conditions import CONDITIONS, spread_by_condition
from fusionvo.metrics.depth import median_scale, valid_depth


def image_scales(depth_net: torch.nn.Module, loader, min_depth: float, max_depth: float) -> dict[int, np.ndarray]:
    """``{seq_id: (N,) k}``: median predicted over median true depth of each test image, in frame order.

    Valid pixels and medians are the depth metric's (:func:`fusionvo.metrics.depth.valid_depth`,
    :func:`~fusionvo.metrics.depth.median_scale`); the prediction is at the true depth's size, as there.
    """
    found: dict[int, list[tuple[int, float]]] = {}
    with torch.no_grad():
        for batch in loader:
            frames, truth = batch["frames"][:, 0], batch.get("depth_gt")
            if truth is None:
                raise ValueError("the run's test split has no depth_gt: it needs data with depth/ maps")
            _, depth = disp_to_depth(depth_net(frames).disp[0], min_depth, max_depth)
            for b in range(frames.shape[0]):
                valid = valid_depth(truth[b])
                k = 1.0 / median_scale(depth[b][valid], truth[b][valid])
                found.setdefault(int(batch["seq_id"][b]), []).append((int(batch["index"][b]), float(k)))
    return {seq: np.array([k for _, k in sorted(pairs)]) for seq, pairs in found.items()}


def run_table(run_dir: Path) -> list[str]:
    cfg = OmegaConf.load(run_dir / "config.yaml")
    datamodule = instantiate(cfg.data)
    datamodule.setup("test")
    depth_net, _, _ = load_model_checkpoint(run_dir / "checkpoints" / "best.ckpt")
    scales = image_scales(depth_net, datamodule.test_dataloader(), cfg.model.min_depth, cfg.model.max_depth)
    names, labels = datamodule.sequences("test"), datamodule.frame_conditions("test")
    rows, pooled, pooled_labels = [], [], []
    for seq, k in scales.items():
        name = names[seq]
        ratio = k / k.mean()
        pooled.append(ratio)
        pooled_labels.append(np.asarray(labels[name])[: len(k)])
        rows.append(f"| {run_dir.name} | {name} | {np.abs(np.diff(np.log(k))).mean():.3f} | "
                    + " | ".join(_cell(spread_by_condition(ratio, pooled_labels[-1]).get(c)) for c in CONDITIONS) + " |")
    total = spread_by_condition(np.concatenate(pooled), np.concatenate(pooled_labels))
    rows.append(f"| {run_dir.name} | all | | " + " | ".join(_cell(total.get(c)) for c in CONDITIONS) + " |")
    return rows


def _cell(value: tuple[float, float, int] | None) -> str:
    return "" if value is None else f"{value[0]:.2f} / {value[1]:.2f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (config.yaml, checkpoints/best.ckpt)")
    args = parser.parse_args(argv)
    for run in args.runs:
        if not (run / "config.yaml").is_file() or not (run / "checkpoints" / "best.ckpt").is_file():
            print(f"{run}: expected a run directory with config.yaml and checkpoints/best.ckpt", file=sys.stderr)
            return 2
    print("| run | seq | mean abs(Δ log k) per frame | " + " | ".join(f"{c} (mean / CV)" for c in CONDITIONS) + " |")
    print("|---|---|---:|" + "---:|" * len(CONDITIONS))
    for run in args.runs:
        print("\n".join(run_table(run)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
