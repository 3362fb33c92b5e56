"""Writing the KITTI odometry layout, in parallel over frame chunks, atomically.

Layout under ``out``::

    sequences/NN/image_2/000000.png   8-bit RGB (stored BGR by cv2, as KITTI PNGs are read)
    sequences/NN/depth/000000.png     16-bit z-depth, metres * 256, 0 = sky/invalid
    sequences/NN/calib.txt            P0..P3 (P2 = the rendered camera, [K | 0]), Tr
    sequences/NN/times.txt            seconds, 1/fps steps
    sequences/NN/conditions.json      per-frame exposure gain, darkness, section label
    poses/NN.txt                      camera-to-world 3x4 row-major, first pose identity
    splits.json, generator_config.json, fingerprint.txt (written last)
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import uuid
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from fusionvo.utils.atomic import WriteError, atomic_write_text, replace_dir

from .config import (
    SyntheticConfig,
    config_content,
    dataset_fingerprint,
    intrinsics,
    sequence_config,
    sequence_dir_name,
    split_names,
    validate_config,
)
from .sequence import MotionPlan, cached_sequence_renderer, plan_motion
from .workers import run_tasks

CHUNK_FRAMES = 16
FINGERPRINT_FILE = "fingerprint.txt"
DEPTH_SCALE = 256.0


def write_calib(path: Path, K: np.ndarray, baseline: float = 0.54) -> None:
    """KITTI-style calib.txt: P0..P3 as 3x4 rows (12 numbers each) and Tr (identity here)."""
    rows = []
    for name, tx in (("P0", 0.0), ("P1", -K[0, 0] * baseline), ("P2", 0.0), ("P3", -K[0, 0] * baseline)):
        P = np.concatenate([K, np.array([[tx], [0.0], [0.0]])], axis=1)
        rows.append(f"{name}: " + " ".join(f"{v:.12e}" for v in P.ravel()))
    rows.append("Tr: " + " ".join(f"{v:.12e}" for v in np.eye(4)[:3].ravel()))
    atomic_write_text(path, "\n".join(rows) + "\n")


def write_poses(path: Path, poses: np.ndarray) -> None:
    """Camera-to-world (N, 4, 4) -> N lines of 12 numbers (3x4 row-major)."""
    atomic_write_text(path, "".join(" ".join(f"{v:.9e}" for v in P[:3].ravel()) + "\n" for P in poses))


def write_times(path: Path, n_frames: int, fps: float) -> None:
    atomic_write_text(path, "".join(f"{i / fps:.6e}\n" for i in range(n_frames)))


def write_conditions(path: Path, plan: MotionPlan) -> None:
    c = plan.conditions
    data = {
        "sections": [{"kind": k, "start": s, "length": n} for k, s, n in plan.sections],
        "gain": [round(float(g), 5) for g in c.gain],
        "darkness": [round(float(d), 5) for d in c.darkness],
        "label": [c.section_of(i) for i in range(plan.n_frames)],
    }
    atomic_write_text(path, json.dumps(data) + "\n")


def encode_depth(depth: np.ndarray) -> np.ndarray:
    """Metres (H, W) -> uint16 metres * 256 (0 stays 0 = invalid)."""
    return np.clip(np.round(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)


def _render_chunk(task: tuple[str, str, int, int, int]) -> int:
    """Worker: render frames [start, stop) of sequence ``index`` into ``root``; returns frames written."""
    cfg_key, root, index, start, stop = task
    seq = cached_sequence_renderer(cfg_key, index)
    compression = [cv2.IMWRITE_PNG_COMPRESSION, seq.cfg.png_compression]
    seq_dir = Path(root) / "sequences" / sequence_dir_name(seq.cfg, index)
    for frame in range(start, stop):
        image, depth = seq.render(frame)
        name = f"{frame:06d}.png"
        # the frames go into the generation's temporary folder, which replaces ``out`` only when complete
        for path, pixels in ((seq_dir / "image_2" / name, cv2.cvtColor(image, cv2.COLOR_RGB2BGR)),
                             (seq_dir / "depth" / name, encode_depth(depth))):
            if not cv2.imwrite(str(path), pixels, compression):
                raise WriteError(errno.EIO, f"{path}: could not be written (cv2.imwrite failed; is the disk full?)")
    return stop - start


def _write_into(cfg: SyntheticConfig, root: Path, progress: bool) -> None:
    """Render the whole dataset into the (empty) directory ``root``; fingerprint.txt last."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    splits = split_names(cfg)
    K = intrinsics(cfg.height, cfg.width)
    (root / "poses").mkdir(parents=True, exist_ok=True)
    tasks = []
    for index in range(cfg.num_sequences):
        seq_cfg = sequence_config(cfg, index)
        cfg_key = json.dumps(asdict(seq_cfg), sort_keys=True)
        plan = plan_motion(seq_cfg, index)
        name = sequence_dir_name(cfg, index)
        seq_dir = root / "sequences" / name
        (seq_dir / "image_2").mkdir(parents=True)
        (seq_dir / "depth").mkdir()
        write_calib(seq_dir / "calib.txt", K)
        write_times(seq_dir / "times.txt", plan.n_frames, cfg.fps)
        write_conditions(seq_dir / "conditions.json", plan)
        write_poses(root / "poses" / f"{name}.txt", plan.poses)
        for start in range(0, plan.n_frames, CHUNK_FRAMES):
            tasks.append((cfg_key, str(root), index, start, min(start + CHUNK_FRAMES, plan.n_frames)))
    total = sum(t[4] - t[3] for t in tasks)
    columns = (TextColumn("synthetic {task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, disable=not progress, transient=False) as bar:
        job = bar.add_task(f"{cfg.height}x{cfg.width}, {cfg.num_sequences} sequences", total=total)
        workers = min(cfg.workers, len(tasks))
        if workers <= 1:
            for task in tasks:
                bar.advance(job, _render_chunk(task))
        else:
            run_tasks(tasks, workers, lambda done: bar.advance(job, done))
    atomic_write_text(root / "splits.json", json.dumps(splits, indent=2) + "\n")
    atomic_write_text(root / "generator_config.json", json.dumps(config_content(cfg), indent=2, sort_keys=True) + "\n")
    atomic_write_text(root / FINGERPRINT_FILE, dataset_fingerprint(cfg) + "\n")


def read_fingerprint(out: str | Path) -> str | None:
    """The fingerprint recorded in ``out/fingerprint.txt``, or None if there is none."""
    path = Path(out) / FINGERPRINT_FILE
    return path.read_text().strip() if path.is_file() else None


def generate_dataset(cfg: SyntheticConfig, out: str | Path, progress: bool = True) -> Path:
    """Render the synthetic dataset for ``cfg`` into ``out`` (KITTI odometry layout); returns ``out``.

    Rendering goes to a temporary sibling directory that replaces ``out`` only when complete, so an
    interrupted run never leaves a dataset that looks finished. An existing ``out`` is replaced only if it
    is empty or a synthetic dataset (has fingerprint.txt); anything else raises FileExistsError.
    """
    validate_config(cfg)
    out = Path(out).expanduser().absolute()
    if out.exists() and not _replaceable(out):
        raise FileExistsError(
            f"{out} exists and is not a synthetic dataset (no {FINGERPRINT_FILE}); refusing to overwrite it. "
            "Choose an empty or new directory."
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_partials(out)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        _write_into(cfg, tmp, progress)
        replace_dir(tmp, out, same=lambda old, new: read_fingerprint(old) == read_fingerprint(new))
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def ensure_synthetic_dataset(cfg: SyntheticConfig, out: str | Path, progress: bool = True) -> Path:
    """Return ``out``, generating the dataset first unless ``out/fingerprint.txt`` matches ``cfg``."""
    validate_config(cfg)
    out = Path(out).expanduser().absolute()
    if read_fingerprint(out) == dataset_fingerprint(cfg):
        return out
    return generate_dataset(cfg, out, progress=progress)


def _remove_stale_partials(out: Path) -> None:
    """Delete temporary directories left by generations of ``out`` whose process no longer exists."""
    for partial in out.parent.glob(f".{out.name}.partial-*"):
        try:
            pid = int(partial.name.rsplit(".partial-", 1)[1].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(partial, ignore_errors=True)
        except (ValueError, PermissionError, IndexError):
            continue  # not ours to judge


def _replaceable(path: Path) -> bool:
    if not path.is_dir():
        return False
    return (path / FINGERPRINT_FILE).is_file() or not any(path.iterdir())


