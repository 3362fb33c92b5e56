"""Run a trained model over whole sequences: trajectories, optional depth maps, metrics.

``python -m fusionvo.odometry ckpt=PATH data.root=ROOT seqs=[9,10]`` (conf/odometry.yaml).

For a sequence of N frames the depth net runs once per frame (N calls' worth, batched) and the
pose net once per consecutive pair (t, t+1), ``batch_size`` pairs at a time. With target = t and
source = t+1 the pose net gives ``T_t→t+1``; the relative motion is ``M_t = T_t→t+1^-1`` and the
camera-to-world trajectory ``P_{t+1} = P_t · M_t`` (docs/architecture.md). The nets run through
:func:`fusionvo.inference.infer_clip`, the pipeline of the training system's test stage: the same
checkpoint, precision and batching give the test stage's trajectory.

Per sequence ``out_dir`` gets ``NN.txt`` (KITTI format), ``NN_tum.txt`` (TUM format, the timestamps of
``sequences/NN/times.txt``, else frame index / 10 Hz), ``NN_topdown.png`` (the path seen from above,
against the aligned ground truth where there is one) and, with ``save_depth``, ``depth/NN/*.png``.
A video or image folder (``data.source``, :mod:`fusionvo.data.folder`) is prepared into its cache at
the checkpoint's image size and runs as sequence ``00``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fusionvo.geometry import DEPTH_RANGE
from fusionvo.inference import DepthOracle, infer_clip
from fusionvo.trajectory import chain_relative_poses, save_kitti_poses, save_tum_poses, sequence_name

log = logging.getLogger(__name__)

PRECISIONS = ("fp32", "bf16")
KITTI_RATE = 10.0  # frames per second behind the TUM timestamps of a sequence without times.txt
DEPTH_PNG_SCALE = 256.0  # KITTI depth PNG convention: uint16 = metres × 256
# The largest depth a uint16 PNG holds at that scale.
_DEPTH_PNG_MAX = 65535.0 / DEPTH_PNG_SCALE

# frame index -> (3, H, W) float32 RGB in [0, 1]
FrameLoader = Callable[[int], torch.Tensor]
# (first frame index, depth (B, 1, H, W) float32 metres) for each batch of newly computed depths
DepthSink = Callable[[int, torch.Tensor], None]


@dataclass
class SequenceOdometry:
    """Result of running the model over one sequence.

    Attributes:
        seq: sequence name (``"09"``).
        poses: ``(N, 4, 4)`` float64 camera-to-world trajectory, ``poses[0] = I``.
        relative: ``(N-1, 4, 4)`` float64 relative motions ``M_t``.
        model_seconds: time spent in the depth and pose nets.
        total_seconds: wall time including reading frames and writing depth maps.
    """

    seq: str
    poses: np.ndarray
    relative: np.ndarray
    model_seconds: float
    total_seconds: float

    @property
    def num_pairs(self) -> int:
        return len(self.relative)

    @property
    def model_ms_per_pair(self) -> float:
        return 1000.0 * self.model_seconds / max(self.num_pairs, 1)

    @property
    def total_ms_per_pair(self) -> float:
        return 1000.0 * self.total_seconds / max(self.num_pairs, 1)


@torch.inference_mode()
def infer_relative_poses(
    depth_net: nn.Module,
    pose_net: nn.Module,
    load_frame: FrameLoader,
    num_frames: int,
    batch_size: int = 8,
    depth_range: tuple[float, float] = (0.1, 100.0),
    on_depth: DepthSink | None = None,
    on_pairs: Callable[[int], None] | None = None,
    threads: int = 2,
    load_depth: FrameLoader | None = None,
) -> tuple[np.ndarray, float]:
    """Relative motions of every consecutive pair of a sequence.

    The depth net sees each frame exactly once: a batch of ``batch_size`` pairs (t … t+B) needs
    B+1 frames, of which the first was the last frame of the previous batch, so its disparity is
    kept. Frames of the next batch are decoded in background threads while the nets run.

    Args:
        depth_net, pose_net: the nets (``eval()`` is called on both).
        load_frame: frame index -> ``(3, H, W)`` float32 RGB in [0, 1] at the nets' image size.
        num_frames: N (at least 2).
        batch_size: pairs per pose-net call.
        depth_range: ``(min_depth, max_depth)`` for ``on_depth`` and the oracle.
        on_depth: called with ``(first index, depth (B, 1, H, W) metres)`` for each batch of frames.
        on_pairs: called with the number of pairs done in each batch (progress bars).
        threads: frame-decoding threads.
        load_depth: frame index -> ``(1, H, W)`` float32 true depth (metres, 0 = invalid): the pose net gets
            it at the depth net's scale instead of the prediction (a ``depth_source=ground_truth`` net).

    Returns:
        ``(N-1, 4, 4)`` float64 motions ``M_t`` and the seconds spent in the nets.
    """
    if num_frames < 2:
        raise ValueError(f"a sequence needs at least 2 frames for one pose, got {num_frames}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    from fusionvo.models import disp_to_depth

    depth_net.eval()
    pose_net.eval()
    starts = list(range(0, num_frames - 1, batch_size))

    def frames_of(start: int) -> list[int]:
        """Frames whose depth a batch starting at ``start`` computes (all but its first after batch 0)."""
        stop = min(start + batch_size, num_frames - 1)
        return list(range(start if start == 0 else start + 1, stop + 1))

    motions: list[torch.Tensor] = []
    model_seconds = 0.0
    prev_rgb = prev_disp = prev_truth = None
    truth = None
    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        pending = pool.map(load_frame, frames_of(starts[0]))
        for k, start in enumerate(starts):
            new_ids = frames_of(start)
            new_rgb = torch.stack(list(pending))
            if load_depth is not None:
                new_truth = torch.stack([load_depth(i) for i in new_ids])
                truth = new_truth if prev_truth is None else torch.cat([prev_truth, new_truth])
            if k + 1 < len(starts):
                pending = pool.map(load_frame, frames_of(starts[k + 1]))  # decode ahead
            tic = time.perf_counter()
            # The nets cast their input to their own dtype / memory format (set_precision).
            rgb = new_rgb if prev_rgb is None else torch.cat([prev_rgb, new_rgb])
            oracle = None if truth is None else DepthOracle(truth, *depth_range)
            clip = infer_clip(depth_net, pose_net, rgb, known_disp=prev_disp, oracle=oracle)  # depth of new_rgb only
            motions.append(clip.motions)
            model_seconds += time.perf_counter() - tic
            if on_depth is not None:
                known = 0 if prev_disp is None else len(prev_disp)
                on_depth(new_ids[0], disp_to_depth(clip.disp[known:], *depth_range)[1])
            if on_pairs is not None:
                on_pairs(len(rgb) - 1)
            prev_rgb, prev_disp = rgb[-1:], clip.disp[-1:]
            prev_truth = None if truth is None else truth[-1:]
    return torch.cat(motions).numpy(), model_seconds


# --------------------------------------------------------------------------- files and sequences


def frame_loader(reader: Any) -> FrameLoader:
    """A :data:`FrameLoader` over a ``fusionvo.data.kitti.FrameReader`` (uint8 HWC → float CHW)."""

    def load(index: int) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(reader.image(index))).permute(2, 0, 1).float().div_(255.0)

    return load


def depth_png_writer(folder: str | Path) -> DepthSink:
    """A :data:`DepthSink` writing ``folder/NNNNNN.png``: uint16 metres × 256 (KITTI depth convention)."""
    import cv2

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)

    def write(first: int, depth: torch.Tensor) -> None:
        values = depth[:, 0].clamp(0.0, _DEPTH_PNG_MAX).mul(DEPTH_PNG_SCALE).round().to(torch.int32).numpy()
        for k, image in enumerate(values.astype(np.uint16)):
            path = out / f"{first + k:06d}.png"
            if not cv2.imwrite(str(path), image):
                raise OSError(f"could not write depth map {path}")

    return write


def default_out_dir(ckpt: str | Path) -> Path:
    """``<run_dir>/odometry/<ckpt stem>`` for ``<run_dir>/checkpoints/X.ckpt``, else ``<ckpt dir>/<stem>_odometry``."""
    ckpt = Path(ckpt)
    if ckpt.parent.name == "checkpoints":
        return ckpt.parent.parent / "odometry" / ckpt.stem
    return ckpt.parent / f"{ckpt.stem}_odometry"


def frame_times(folder: str | Path, num_frames: int) -> np.ndarray:
    """Seconds ``(N,)`` of a sequence's frames: its ``times.txt`` (KITTI layout, one number a line), else
    ``index / 10 Hz`` (also, with a warning, when the file is malformed or has another count)."""
    path = Path(folder) / "times.txt"
    if path.is_file():
        try:
            times = np.loadtxt(path, dtype=np.float64, ndmin=1)
            if times.shape == (num_frames,):
                return times
            why = f"{times.size} timestamps for {num_frames} frames"
        except ValueError as err:
            why = f"not one number a line ({err})"
        log.warning("%s: %s; the TUM timestamps are frame index / %g Hz", path, why, KITTI_RATE)
    return np.arange(num_frames) / KITTI_RATE


def plot_top_down(
    path: str | Path, poses: np.ndarray, gt: np.ndarray | None = None, alignment: str = "7dof",
    label: str = "predicted", title: str = "",
) -> Path:
    """The trajectory ``(N, 4, 4)`` seen from above (x right, z forward) as a PNG.

    With ground truth ``gt`` ``(N, 4, 4)`` the prediction is aligned to it as the metrics align
    (``alignment``) and drawn against it (:func:`fusionvo.plots.plot_trajectories`); without, alone,
    in its own (monocular: arbitrary) scale.
    """
    from fusionvo import plots
    from fusionvo.trajectory import rebase

    if gt is not None:
        from fusionvo.metrics.odometry import align_trajectory

        origin = rebase(gt)
        aligned, _ = align_trajectory(rebase(poses), origin, alignment)
        return plots.plot_trajectories(origin, {label: aligned}, path, title)
    return plots.plot_trajectories(None, {label: poses}, path, title)  # alone, in its own scale


def folder_source(settings: Mapping[str, Any]) -> Any:
    """The checked :class:`fusionvo.data.folder.FolderSource` of ``data.*`` settings (``source``,
    ``intrinsics``, ``fps``, ``source_fps``, ``poses``, ``crop``; conf/odometry.yaml)."""
    from fusionvo.data.folder import FolderSource

    return FolderSource.from_config(
        settings.get("source"), settings.get("intrinsics"), settings.get("fps"), settings.get("source_fps"),
        settings.get("poses"), bool(settings.get("crop") or False),
    )


def run_sequence(
    depth_net: nn.Module,
    pose_net: nn.Module,
    meta: dict[str, Any],
    root: str | Path,
    seq: int | str,
    out_dir: str | Path,
    batch_size: int = 8,
    save_depth: bool = False,
    progress: Any = None,
    threads: int = 2,
) -> tuple[SequenceOdometry, np.ndarray | None]:
    """Run the nets over sequence ``seq`` of the KITTI-layout ``root``; write ``out_dir/NN.txt`` (KITTI
    format) and ``out_dir/NN_tum.txt`` (TUM format, timestamps of :func:`frame_times`).

    Args:
        meta: the checkpoint meta (``image_size``, ``min_depth``, ``max_depth``).
        save_depth: also write ``out_dir/depth/NN/NNNNNN.png`` (uint16, metres × 256).
        progress: a ``rich.progress.Progress`` to show a bar in (None: no bar).

    Returns:
        The odometry result and the ground-truth poses ``(N, 4, 4)`` (None without ``poses/NN.txt``).

    Raises:
        FileNotFoundError: the root or the sequence does not exist (the message lists the sequences found).
    """
    from fusionvo.data.kitti import FrameReader, check_root, load_sequence

    name = sequence_name(seq)
    sequence = load_sequence(check_root(Path(root)), name)
    size = tuple(int(s) for s in meta["image_size"])
    reader = FrameReader(sequence, size)
    load_depth = None
    if meta.get("depth_source", "predicted") == "ground_truth":  # the oracle bound: it takes the true depth
        if not reader.has_depth:
            raise ValueError(f"{sequence.folder}: no depth/ folder, and the checkpoint's pose net was trained on "
                             f"depth_source=ground_truth: it takes the sequence's true depth")
        load_depth = lambda index: torch.from_numpy(np.array(reader.depth(index), dtype=np.float32))[None]  # noqa: E731
    out = Path(out_dir)
    on_depth = depth_png_writer(out / "depth" / name) if save_depth else None
    task = None
    if progress is not None:
        task = progress.add_task(f"sequence {name}", total=len(reader) - 1)
    tic = time.perf_counter()
    relative, model_seconds = infer_relative_poses(
        depth_net,
        pose_net,
        frame_loader(reader),
        len(reader),
        batch_size=batch_size,
        depth_range=(float(meta.get("min_depth", DEPTH_RANGE[0])), float(meta.get("max_depth", DEPTH_RANGE[1]))),
        on_depth=on_depth,
        on_pairs=None if task is None else (lambda n: progress.advance(task, n)),
        threads=threads,
        load_depth=load_depth,
    )
    poses = chain_relative_poses(relative)
    save_kitti_poses(out / f"{name}.txt", poses)
    save_tum_poses(out / f"{name}_tum.txt", poses, frame_times(sequence.folder, len(poses)))
    result = SequenceOdometry(name, poses, relative, model_seconds, time.perf_counter() - tic)
    return result, sequence.poses


def evaluate(
    results: Sequence[SequenceOdometry], gt: dict[str, np.ndarray], alignment: str = "7dof"
) -> dict[str, dict[str, float]]:
    """KITTI odometry metrics of every sequence with ground truth, plus their ``"average"``."""
    from fusionvo.metrics import average_summaries, kitti_odometry_metrics

    summaries = {
        r.seq: kitti_odometry_metrics(r.poses, gt[r.seq], alignment=alignment).summary() for r in results if r.seq in gt
    }
    if summaries:
        summaries["average"] = average_summaries(list(summaries.values()))
    return summaries


def run_odometry(
    ckpt: str | Path,
    root: str | Path,
    seqs: Sequence[int | str] | int | str,
    out_dir: str | Path | None = None,
    batch_size: int = 8,
    precision: str = "fp32",
    save_depth: bool = False,
    alignment: str = "7dof",
    threads: int = 2,
    progress: bool = True,
    compile: bool = False,
    folder: Mapping[str, Any] | None = None,
    allow_import: str | Sequence[str] | None = None,
) -> dict[str, Any]:
    """Load a checkpoint, run it over ``seqs`` of ``root``, write trajectories (and metrics.json).

    ``compile``: run ``torch.compile`` of frozen copies of the nets (:func:`fusionvo.models.freeze`:
    batch norms folded, channel-exchange decisions fixed) instead of the nets as trained. The first
    calls of each batch shape compile (20-30 s per net and shape on 2 cores); then a pair takes 7 %
    (fp32) to 17 % (bf16) less time at 192x640 (experiments/results/pose_inference_cpu.md). Results
    equal the plain nets' up to float rounding.

    ``allow_import``: packages whose pose-net class a checkpoint may name (a plug-in, docs/extending.md).

    ``folder``: the ``data.*`` keys of a video or image folder (``source``, ``intrinsics``, ``fps``,
    ``source_fps``, ``poses``, ``crop``, ``cache_dir``; :mod:`fusionvo.data.folder`): it is prepared
    at the checkpoint's image size and run as sequence ``00`` of its cache, in place of ``root`` and ``seqs``.

    Returns:
        ``{"out_dir", "results": [SequenceOdometry], "metrics": {seq: {...}, "average": {...}} | {},
        "metrics_path": Path | None}``.

    Raises:
        FileNotFoundError: missing checkpoint, dataset root or sequence.
        ValueError: a checkpoint without fusionvo meta, a bad option value.
    """
    from fusionvo.checkpoint import load_model_checkpoint
    from fusionvo.metrics import ALIGNMENTS
    from fusionvo.models import freeze, set_precision
    from fusionvo.utils.run_files import write_metrics_json

    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r}: expected one of {', '.join(PRECISIONS)}")
    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment={alignment!r}: expected one of {', '.join(ALIGNMENTS)}")
    if isinstance(seqs, str | int):
        seqs = [seqs]  # seqs=9 on the command line
    if not len(seqs):
        raise ValueError("seqs=[]: expected a non-empty list of sequences, e.g. seqs=[9,10]")
    names = [sequence_name(s) for s in seqs]  # validates before the (slow) checkpoint load
    ckpt = Path(ckpt)
    if not ckpt.is_file():
        raise FileNotFoundError(f"ckpt={ckpt}: checkpoint file not found")
    from fusionvo.data.kitti import check_root, load_sequence

    source = None if folder is None else folder_source(folder)  # checked before the checkpoint load too
    for name in names if source is None else ():  # the layout, calibration, headers and poses, likewise
        load_sequence(check_root(Path(root)), name)
    depth_net, pose_net, meta = load_model_checkpoint(ckpt, allow_import=allow_import)
    if "image_size" not in meta:
        raise ValueError(f"{ckpt}: checkpoint meta has no 'image_size' [H, W]")
    if meta.get("depth_source", "predicted") != "predicted" and source is not None:
        raise ValueError(
            f"{ckpt}: its pose net was trained on depth_source={meta['depth_source']} (the oracle bound), and a "
            f"video or image folder has no true depth to feed it: run it on a KITTI-layout root with depth/ maps"
        )
    if source is not None:  # the video or images at the nets' input size: sequence 00 of the cache
        from fusionvo.data.folder import SEQUENCE, prepare_folder

        cache_dir = folder.get("cache_dir") or "data/folder_cache"
        root, names = prepare_folder(source, tuple(meta["image_size"]), cache_dir, progress=progress), [SEQUENCE]
    set_precision(depth_net, precision)
    set_precision(pose_net, precision)
    if compile:
        depth_net, pose_net = (torch.compile(freeze(net)) for net in (depth_net, pose_net))
    out = Path(out_dir) if out_dir is not None else default_out_dir(ckpt)
    out.mkdir(parents=True, exist_ok=True)

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), disable=not progress
    )
    results: list[SequenceOdometry] = []
    gt: dict[str, np.ndarray] = {}
    with bar:
        for name in names:
            result, gt_poses = run_sequence(
                depth_net, pose_net, meta, root, name, out, batch_size, save_depth, bar, threads
            )
            results.append(result)
            plot_top_down(out / f"{name}_topdown.png", result.poses, gt_poses, alignment,
                          label=str(meta["pose_net"].get("name", "predicted")), title=f"sequence {name}")
            if gt_poses is not None:
                gt[name] = gt_poses
    metrics = evaluate(results, gt, alignment)
    metrics_path = None
    if metrics:
        record = {
            "ckpt": str(ckpt),
            "fusion": meta["pose_net"].get("name"),
            "data_root": str(root),
            "alignment": alignment,
            "precision": precision,
            "compile": bool(compile),
            "batch_size": batch_size,
            "test": metrics,
            "no_ground_truth": [r.seq for r in results if r.seq not in gt],
            "timing": {
                r.seq: {
                    "pairs": r.num_pairs,
                    "model_ms_per_pair": r.model_ms_per_pair,
                    "total_ms_per_pair": r.total_ms_per_pair,
                }
                for r in results
            },
        }
        metrics_path = write_metrics_json(out, record)  # NaN (too short for t_rel) -> null
    return {"out_dir": out, "results": results, "metrics": metrics, "metrics_path": metrics_path, "meta": meta}


def print_summary(summary: dict[str, Any]) -> None:
    """Timing per sequence, then the metrics table (rich)."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    timing = Table(title=f"odometry → {summary['out_dir']}")
    for column in ("sequence", "pairs", "model ms/pair", "total ms/pair"):
        timing.add_column(column, justify="right")
    for r in summary["results"]:
        timing.add_row(r.seq, str(r.num_pairs), f"{r.model_ms_per_pair:.1f}", f"{r.total_ms_per_pair:.1f}")
    console.print(timing)
    metrics = summary["metrics"]
    if not metrics:
        console.print("no ground truth (<root>/poses/NN.txt) for these sequences: no metrics")
        return
    table = Table(title="KITTI odometry metrics")
    columns = (("t_rel", "t_rel (%)"), ("r_rel", "r_rel (deg/100m)"), ("ate_rmse", "ATE (m)"),
               ("rpe_trans", "RPE t (m)"), ("rpe_rot", "RPE r (deg)"))
    table.add_column("sequence")
    for _, title in columns:
        table.add_column(title, justify="right")
    for seq, values in metrics.items():
        table.add_row(seq, *[f"{values[key]:.3f}" for key, _ in columns])
    console.print(table)
    console.print(f"wrote {summary['metrics_path']}")


def task(cfg: Any) -> None:
    """The Hydra task function: check, run, print the summary (:func:`fusionvo.utils.cli.run_job`)."""
    from fusionvo.utils.cli import run_job

    run_job(lambda: _run(cfg), debug=cfg.get("debug", False), prog="fusionvo.odometry")


def _run(cfg: Any) -> None:
    from omegaconf import OmegaConf

    from fusionvo.models import tune_cpu_allocator
    from fusionvo.utils.cli import require

    ckpt = require(cfg, "ckpt", "python -m fusionvo.odometry ckpt=<run_dir>/checkpoints/best.ckpt data.root=ROOT")
    folder = cfg.data if cfg.data.get("source") is not None else None  # a video or image folder
    root = None if folder is not None else require(
        cfg, "data.root", f"python -m fusionvo.odometry ckpt={ckpt} data.root=<KITTI-layout root> "
                          f"(or data.source=<video or image folder>)")
    tune_cpu_allocator()
    if cfg.num_threads is not None:
        torch.set_num_threads(int(cfg.num_threads))
    summary = run_odometry(
        ckpt=ckpt,
        root=root,
        seqs=list(cfg.seqs) if OmegaConf.is_list(cfg.seqs) else cfg.seqs,
        out_dir=cfg.out_dir,
        batch_size=int(cfg.batch_size),
        precision=str(cfg.precision),
        save_depth=bool(cfg.save_depth),
        alignment=str(cfg.alignment),
        progress=bool(cfg.progress),
        compile=bool(cfg.compile),
        folder=folder,
        allow_import=cfg.get("allow_import"),
    )
    print_summary(summary)


def main(argv: list[str] | None = None) -> None:
    """``python -m fusionvo.odometry ARGS`` in this process (``argv``: ARGS, None: ``sys.argv[1:]``); a
    failure ends in ``SystemExit`` with the code of :mod:`fusionvo.utils.cli`."""
    from fusionvo.utils.cli import run_hydra_app

    run_hydra_app(task, "odometry", argv, prog="fusionvo.odometry")


if __name__ == "__main__":
    main()
