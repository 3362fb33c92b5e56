"""Odometry plots (PNG, matplotlib's Agg canvas; no pyplot state, safe in workers and tests).

- :func:`plot_trajectories`: top-down x-z paths, ground truth against one or several methods (paper Fig. 4).
- :func:`plot_segment_errors`: t_rel and r_rel against sub-sequence length.
- :func:`plot_rpe_along_sequence`: relative translation error of consecutive frames along the
  sequence (paper Fig. 3), the hard sections of the sequence (over-exposure, low light, repetitive
  texture) shaded.
- :func:`plot_sequence`: the three figures above for one sequence and any methods, the one place that
  moves every result into the ground truth's first-frame coordinates.
- :func:`plot_gamma_histograms`: the BN scaling factors γ of every channel-exchange layer per stream,
  with the exchange threshold (the paper's analysis of γ).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "SECTION_COLORS",
    "plot_gamma_histograms",
    "plot_rpe_along_sequence",
    "plot_segment_errors",
    "plot_sequence",
    "plot_trajectories",
]

_DPI = 110
SECTION_COLORS: dict[str, str] = {"overexposed": "gold", "low_light": "tab:purple", "repetitive": "tab:green"}


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")
    return path


def plot_trajectories(
    gt: np.ndarray | None, methods: Mapping[str, np.ndarray], path: str | Path, title: str = ""
) -> Path:
    """Top-down view (x right, z forward) of the ground truth and each method's path.

    Args:
        gt: ``(M, 4, 4)`` ground-truth camera-to-world poses; None: the methods alone, in their own
            (monocular: arbitrary) scale, starting at the first method's first pose.
        methods: ``{name: (N, 4, 4) poses}`` in the ground truth's frame (i.e. aligned).
        path: output PNG.
        title: figure title (e.g. ``"Sequence 09"``).

    Returns:
        The PNG path.
    """
    fig = Figure(figsize=(6, 6))
    ax = fig.add_subplot()
    start = gt if gt is not None else next(iter(methods.values()))
    if gt is not None:
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], color="black", linestyle="--", linewidth=1.5, label="Ground truth")
    ax.plot(start[0, 0, 3], start[0, 2, 3], "ko", markersize=5, label="Start")
    for name, poses in methods.items():
        ax.plot(poses[:, 0, 3], poses[:, 2, 3], linewidth=1.2, label=name)
    ax.set_aspect("equal", adjustable="datalim")
    unit = "m" if gt is not None else "arbitrary scale"
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"z ({unit})")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def plot_segment_errors(
    per_length: Mapping[str, Mapping[int, tuple[float, float]]], path: str | Path, title: str = ""
) -> Path:
    """Translation (%) and rotation (deg / 100 m) error against sub-sequence length, per method.

    Args:
        per_length: ``{name: {length m: (t_rel %, r_rel deg/100m)}}`` (``OdometryResult.per_length``).
        path: output PNG.
        title: figure title.

    Returns:
        The PNG path.
    """
    fig = Figure(figsize=(10, 4))
    ax_t, ax_r = fig.subplots(1, 2)
    for name, errors in per_length.items():
        lengths = sorted(errors)
        ax_t.plot(lengths, [errors[n][0] for n in lengths], "s-", label=name)
        ax_r.plot(lengths, [errors[n][1] for n in lengths], "s-", label=name)
    ax_t.set_ylabel("Translation error (%)")
    ax_r.set_ylabel("Rotation error (deg / 100 m)")
    for ax in (ax_t, ax_r):
        ax.set_xlabel("Path length (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def plot_rpe_along_sequence(
    errors: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | Path,
    title: str = "",
    sections: Sequence[tuple[str, int, int]] = (),
) -> Path:
    """Relative translation error of consecutive frames against the frame index, per method.

    Each hard section is shaded (one ``axvspan`` over frames ``start .. start + length``) in the
    colour of its kind (:data:`SECTION_COLORS`), with one legend entry per kind. Every span carries
    the matplotlib ``gid`` ``"section-<i>-<kind>"`` (i = its position in ``sections``), which an SVG
    output (``path`` ending in ``.svg``) keeps as the element id: a test can count the shaded spans.

    Args:
        errors: ``{name: (frame_ids (K,), translation error (K,) m)}``
            (``OdometryResult.rpe_frame_ids``, ``.rpe_trans_per_frame``).
        path: output image (PNG; any format matplotlib writes).
        title: figure title.
        sections: ``[(kind, start frame, length in frames), ...]``
            (:func:`fusionvo.metrics.load_sections`); ``()`` shades nothing.

    Returns:
        The image path.
    """
    fig = Figure(figsize=(10, 3.5))
    ax = fig.add_subplot()
    shaded: set[str] = set()
    for i, (kind, start, length) in enumerate(sections):
        ax.axvspan(start, start + length, color=SECTION_COLORS.get(kind, "tab:gray"), alpha=0.18, linewidth=0,
                   label=None if kind in shaded else kind.replace("_", " "), gid=f"section-{i}-{kind}")
        shaded.add(kind)
    for name, (frames, trans) in errors.items():
        ax.plot(frames, trans, linewidth=0.8, label=name)
    ax.set_xlabel("Frame")
    ax.set_ylabel("Relative translation error (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_sequence(
    seq: str,
    gt_poses: np.ndarray,
    results: Mapping[str, object],
    plot_dir: str | Path,
    sections: Sequence[tuple[str, int, int]] = (),
    title: str | None = None,
) -> list[Path]:
    """``trajectory_<seq>.png``, ``segment_errors_<seq>.png`` (if any segment) and ``rpe_<seq>.png``.

    Args:
        seq: the sequence name (file names, default title).
        gt_poses: its ground-truth camera-to-world poses ``(N, 4, 4)``.
        results: ``{method: OdometryResult}`` (:func:`fusionvo.metrics.kitti_odometry_metrics`); each
            ``aligned`` trajectory lives in the ground truth re-based to its first held frame and is
            moved to frame 0's here.
        plot_dir: output folder.
        sections: the hard sections ``[(kind, start, length), ...]`` shaded in the rpe figure.
        title: default ``Sequence <seq>``.

    Returns:
        The images written.
    """
    from fusionvo.trajectory import rebase

    plot_dir, title = Path(plot_dir), title or f"Sequence {seq}"
    origin = rebase(gt_poses)
    paths = [plot_trajectories(origin, {name: r.aligned_in_sequence_frame(gt_poses) for name, r in results.items()},
                               plot_dir / f"trajectory_{seq}.png", title)]
    per_length = {name: r.per_length for name, r in results.items() if r.per_length}
    if per_length:
        paths.append(plot_segment_errors(per_length, plot_dir / f"segment_errors_{seq}.png", title))
    paths.append(plot_rpe_along_sequence({name: (r.rpe_frame_ids, r.rpe_trans_per_frame) for name, r in results.items()},
                                         plot_dir / f"rpe_{seq}.png", title, sections=sections))
    return paths


def plot_gamma_histograms(gammas: Mapping[str, np.ndarray], threshold: float, path: str | Path) -> Path:
    """One panel per channel-exchange layer: histograms of ``|γ|`` of both streams and the threshold.

    Args:
        gammas: ``{layer: (2, C) γ}`` (stream 0 = RGB, stream 1 = depth; tensors or arrays).
        threshold: the exchange threshold on ``|γ|`` (a dashed line; channels left of it are exchanged
            where the mode allows).
        path: output PNG.
    """
    if not gammas:
        raise ValueError("plot_gamma_histograms: no channel-exchange layers given")
    values = {name: np.abs(np.asarray(g, dtype=np.float64)) for name, g in gammas.items()}
    top = max(float(v.max()) for v in values.values())
    bins = np.linspace(0.0, max(top, 2 * threshold) * 1.02, 41)
    cols = 4
    rows = -(-len(values) // cols)
    fig = Figure(figsize=(3.2 * cols, 2.3 * rows))
    for index, (name, gamma) in enumerate(values.items()):
        ax = fig.add_subplot(rows, cols, index + 1)
        for stream, (label, color) in enumerate((("rgb", "tab:red"), ("depth", "tab:blue"))):
            exchanged = int((gamma[stream] < threshold).sum())
            ax.hist(gamma[stream], bins=bins, alpha=0.55, color=color, label=f"{label} ({exchanged}<thr)")
        ax.axvline(threshold, color="k", linestyle="--", linewidth=0.8)
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=6)
    fig.suptitle(f"|γ| of the channel-exchange batch norms (threshold {threshold:g})", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)
