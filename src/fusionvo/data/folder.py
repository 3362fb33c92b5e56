"""A user's own video or folder of images as a KITTI-layout dataset (``data=folder``).

The source is prepared once into a cache folder that the KITTI reader (:mod:`fusionvo.data.kitti`)
reads, ``<cache_dir>/<source stem>-<key>/``::

    sequences/00/image_2/000000.png …   the kept frames at height × width (8-bit RGB PNG)
    sequences/00/calib.txt              ``P2:`` the intrinsics scaled to the stored frames
    sequences/00/times.txt              seconds of each kept frame (the video's timestamps, or index / rate)
    poses/00.txt                        ground truth of the kept frames, only when ``poses`` is given
    source.json                         the source, its size and rate, K before and after, the kept frames
    fingerprint.txt                     written last; the cache is reused while it matches

``<key>`` is the start of the fingerprint, a hash of the source (path, byte size and modification
time; of every image for a folder), the frame size, the frame rates, the intrinsics, the crop and the
poses file. A cache is built in a temporary folder beside it and renamed into place when complete.

Frames: a video is decoded with OpenCV (any container and codec its FFmpeg reads); a folder's images
(``.png .jpg .jpeg .bmp .tif .tiff .webp .ppm .pgm``) are taken in natural name order (``f2`` before
``f10``) and must share one size. ``fps`` keeps every ``k = round(rate / fps)``-th frame, ``rate``
being the video's own frame rate or, for an image folder, ``source_fps``; the timestamps are the
video's (``CAP_PROP_POS_MSEC``), else ``index / rate`` (10 Hz for a folder without ``source_fps``).

Intrinsics (``intrinsics``), exactly one form, for the source frames as stored:

* ``fx fy cx cy``: pixels;
* ``calib``: a KITTI ``calib.txt``, its ``P2`` row;
* ``fov_deg``: a horizontal field-of-view guess, ``fx = fy = (W / 2) / tan(fov / 2)``, principal
  point at the image centre ``((W − 1) / 2, (H − 1) / 2)``.

``crop: true`` first cuts the centre of each frame to the aspect ratio of ``height × width``
(``cx``, ``cy`` shift by the cut); then the frames are resized and K scaled with
:func:`fusionvo.data.kitti.scale_intrinsics`. Example: a 1280×720 video with ``fx = 1000, cx = 639.5``
stored at 192×320 has ``fx = 250, cx = 159.5``.

Splits (:class:`FolderDataModule`): train = the first ``1 − val_fraction`` of the frames, val = the
rest, test = the whole sequence; all three are named ``00``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import re
import shutil
import uuid
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fusionvo.data.datamodule import MIN_FRAMES, SPLITS, KittiOdometryDataModule
from fusionvo.data.kitti import (
    FrameReader,
    load_sequence,
    read_calib_p2,
    read_poses,
    resize_image,
    scale_intrinsics,
)
from fusionvo.schema import RULES
from fusionvo.utils.atomic import atomic_write_text, replace_dir

__all__ = [
    "FolderDataModule",
    "FolderSource",
    "FrameRange",
    "Intrinsics",
    "SEQUENCE",
    "prepare_folder",
    "read_fingerprint",
]

log = logging.getLogger(__name__)

SEQUENCE = "00"  # the one sequence of a folder cache
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
MIN_IMAGES = 3  # one training snippet (t−1, t, t+1)
FOLDER_RATE = 10.0  # seconds of an image folder's frames without source_fps: KITTI's 10 Hz
FINGERPRINT_FILE = "fingerprint.txt"
CACHE_VERSION = 1  # bump when the cache's content changes for the same settings
_INTRINSIC_KEYS = ("fx", "fy", "cx", "cy")
_DIGITS = re.compile(r"(\d+)")


# ------------------------------------------------------------------------------------- settings


def _number(key: str, value: Any, positive: bool = True) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{key}={value!r}: expected a finite number")
    if positive and value <= 0:
        raise ValueError(f"{key}={value!r}: expected a number > 0")
    return float(value)


@dataclass(frozen=True)
class Intrinsics:
    """The camera intrinsics of the source frames, given in one of three forms (module docstring).

    Build it with :meth:`from_mapping`, which checks that exactly one form is complete.
    """

    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    calib: Path | None = None
    fov_deg: float | None = None
    calib_K: tuple[float, ...] | None = None  # the 9 numbers of P2[:, :3], read once

    @classmethod
    def from_mapping(cls, value: Mapping[str, Any] | None, key: str = "data.intrinsics") -> Intrinsics:
        """Check ``{fx, fy, cx, cy, calib, fov_deg}`` (None = not given) and read the calib file.

        Raises:
            ValueError: no form given, more than one, an incomplete ``fx fy cx cy``, an unknown key,
                a calib file that is missing or has no ``P2`` row, a field of view outside (0, 180).
        """
        value = dict(value or {})
        unknown = sorted(set(value) - {*_INTRINSIC_KEYS, "calib", "fov_deg"})
        if unknown:
            raise ValueError(f"{key}.{unknown[0]}: unknown key; expected fx, fy, cx, cy, calib or fov_deg")
        pixels = {k: _number(f"{key}.{k}", value.get(k), positive=k in ("fx", "fy")) for k in _INTRINSIC_KEYS}
        given = [k for k, v in pixels.items() if v is not None]
        forms = (["fx/fy/cx/cy"] if given else []) + [k for k in ("calib", "fov_deg") if value.get(k) is not None]
        if not forms:
            raise ValueError(
                f"{key}: no intrinsics given; set {key}.fx/fy/cx/cy (pixels of the source frames), {key}.calib "
                f"(a KITTI calib.txt with a P2 row) or {key}.fov_deg (a horizontal field of view in degrees)"
            )
        if len(forms) > 1:
            raise ValueError(f"{key}: {' and '.join(forms)} are given; expected one of fx/fy/cx/cy, calib, fov_deg")
        if given and len(given) < 4:
            missing = [k for k in _INTRINSIC_KEYS if pixels[k] is None]
            raise ValueError(f"{key}: fx, fy, cx and cy go together; {', '.join(missing)} not given")
        if given:
            return cls(**pixels)
        if value.get("fov_deg") is not None:
            fov = _number(f"{key}.fov_deg", value["fov_deg"])
            if fov >= 180:
                raise ValueError(f"{key}.fov_deg={fov:g}: expected a horizontal field of view in (0, 180) degrees")
            return cls(fov_deg=fov)
        calib = Path(str(value["calib"])).expanduser()
        if not calib.is_file():
            raise ValueError(f"{key}.calib={calib}: file not found (expected a KITTI calib.txt with a P2 row)")
        try:
            K = read_calib_p2(calib)[:, :3]
        except ValueError as err:
            raise ValueError(f"{key}.calib: {err}") from None
        return cls(calib=calib.absolute(), calib_K=tuple(float(v) for v in K.ravel()))

    def matrix(self, size: tuple[int, int]) -> np.ndarray:
        """(3, 3) float64 K for source frames of ``size = (H, W)``."""
        height, width = size
        if self.calib_K is not None:
            return np.asarray(self.calib_K, dtype=np.float64).reshape(3, 3)
        if self.fov_deg is not None:
            f = 0.5 * width / math.tan(math.radians(self.fov_deg) / 2)
            return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def content(self) -> dict[str, Any]:
        """What the fingerprint hashes (the calib's numbers, not only its path)."""
        if self.calib_K is not None:
            return {"calib": str(self.calib), "K": list(self.calib_K)}
        if self.fov_deg is not None:
            return {"fov_deg": self.fov_deg}
        return {k: getattr(self, k) for k in _INTRINSIC_KEYS}


def _natural_key(path: Path) -> list[Any]:
    return [int(part) if part.isdigit() else part.lower() for part in _DIGITS.split(path.name)]


def list_images(folder: Path) -> list[Path]:
    """The images of ``folder`` (:data:`IMAGE_SUFFIXES`) in natural name order; at least :data:`MIN_IMAGES`.

    Raises:
        ValueError: fewer than three images.
    """
    images = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                    key=_natural_key)
    if len(images) < MIN_IMAGES:
        raise ValueError(
            f"data.source={folder}: {len(images)} image(s) ({' '.join(IMAGE_SUFFIXES)}), expected at least "
            f"{MIN_IMAGES} (a training snippet is three frames)"
        )
    return images


def _open_video(path: Path) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise ValueError(
            f"data.source={path}: OpenCV cannot read this file as a video (not a video, corrupt, or a codec "
            f"its FFmpeg lacks); expected a video file or a folder of images"
        )
    return capture


def _stat(path: Path) -> list[Any]:
    info = path.stat()
    return [info.st_size, info.st_mtime_ns]


@dataclass(frozen=True)
class FolderSource:
    """A checked video or image folder and how to prepare it (see the module docstring).

    Attributes:
        path: the video file or image folder (absolute).
        intrinsics: K of the source frames.
        fps: target frame rate (None: every frame).
        source_fps: the source's frame rate (image folders; overrides a video's own when given).
        poses: a KITTI poses file with one line per source frame (before subsampling), or None.
        crop: cut the frames' centre to the target aspect ratio before resizing.
        images: the folder's images in order (empty for a video).
    """

    path: Path
    intrinsics: Intrinsics
    fps: float | None = None
    source_fps: float | None = None
    poses: Path | None = None
    crop: bool = False
    images: tuple[Path, ...] = ()

    @property
    def is_video(self) -> bool:
        return not self.images

    @classmethod
    def from_config(
        cls,
        source: Any,
        intrinsics: Mapping[str, Any] | None,
        fps: Any = None,
        source_fps: Any = None,
        poses: Any = None,
        crop: bool = False,
    ) -> FolderSource:
        """Check the settings (the ``data.*`` keys of conf/data/folder.yaml) without decoding a frame.

        Raises:
            ValueError: a missing or unreadable source, an image folder with fewer than 3 images,
                bad intrinsics (:meth:`Intrinsics.from_mapping`), a bad rate, a missing poses file.
        """
        if source is None or str(source).strip() in ("", "???"):
            raise ValueError("data.source is not set: give a video file or a folder of images (data.source=PATH)")
        path = Path(str(source)).expanduser().absolute()
        if not path.exists():
            raise ValueError(f"data.source={path}: no such file or folder (expected a video file or a folder of images)")
        images = tuple(list_images(path)) if path.is_dir() else ()
        if not images:
            _open_video(path).release()
        intr = Intrinsics.from_mapping(intrinsics)
        fps_value = _number("data.fps", fps)
        rate = _number("data.source_fps", source_fps)
        if images and fps_value is not None and rate is None:
            raise ValueError(
                f"data.fps={fps_value:g} on an image folder needs data.source_fps (the images' frame rate) to "
                f"know which frames to keep"
            )
        poses_path = None
        if poses is not None:
            poses_path = Path(str(poses)).expanduser().absolute()
            if not poses_path.is_file():
                raise ValueError(f"data.poses={poses_path}: file not found (expected KITTI poses, one line a source frame)")
        return cls(path, intr, fps_value, rate, poses_path, bool(crop), images)

    def fingerprint(self, size: tuple[int, int]) -> str:
        """A stable hex hash of everything that decides the cache's content at ``size = (H, W)``."""
        files = [[p.name, *_stat(p)] for p in self.images] if self.images else _stat(self.path)
        payload = {
            "version": CACHE_VERSION, "source": str(self.path), "files": files, "size": [int(s) for s in size],
            "fps": self.fps, "source_fps": self.source_fps, "intrinsics": self.intrinsics.content(),
            "crop": self.crop, "poses": None if self.poses is None else [str(self.poses), *_stat(self.poses)],
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20]

    def cache_root(self, cache_dir: str | Path, size: tuple[int, int]) -> Path:
        """``<cache_dir>/<stem>-<first 12 hex digits of the fingerprint>`` (absolute)."""
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", self.path.stem)[:40] or "source"
        return Path(cache_dir).expanduser().absolute() / f"{stem}-{self.fingerprint(size)[:12]}"


# -------------------------------------------------------------------------------------- frames


@dataclass
class _Frames:
    """The kept frames of a source, decoded lazily: ``frames`` yields ``(source index, seconds, BGR, name)``."""

    frames: Iterator[tuple[int, float, np.ndarray, str]]
    rate: float | None  # frames per second of the source
    step: int  # every step-th frame is kept
    total: int | None  # source frames, when known up front
    counted: Callable[[], int]  # source frames seen so far


def _step(rate: float | None, fps: float | None, what: str) -> int:
    if fps is None:
        return 1
    if rate is None:
        raise ValueError(f"data.fps={fps:g}: {what} gives no frame rate; set data.source_fps")
    if fps > rate:
        log.warning("data.fps=%g is above the source's %g frames per second: every frame is kept", fps, rate)
    return max(1, round(rate / fps))


def _video_frames(source: FolderSource) -> _Frames:
    capture = _open_video(source.path)
    own = capture.get(cv2.CAP_PROP_FPS)
    rate = source.source_fps or (float(own) if own and math.isfinite(own) and own > 0 else None)
    step = _step(rate, source.fps, f"the video {source.path}")
    total = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0) or None
    seen = [0]

    def frames() -> Iterator[tuple[int, float, np.ndarray, str]]:
        try:
            while capture.grab():
                index = seen[0]
                seen[0] += 1
                if index % step:
                    continue
                stamp = capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0  # of the frame just grabbed
                ok, bgr = capture.retrieve()
                if not ok or bgr is None:
                    raise ValueError(f"data.source={source.path}: frame {index} cannot be decoded (corrupt video?)")
                yield index, stamp, bgr, f"{source.path} frame {index}"
        finally:
            capture.release()

    return _Frames(frames(), rate, step, total, lambda: seen[0])


def _image_frames(source: FolderSource) -> _Frames:
    rate = source.source_fps
    step = _step(rate, source.fps, "an image folder")

    def frames() -> Iterator[tuple[int, float, np.ndarray, str]]:
        for index in range(0, len(source.images), step):
            path = source.images[index]
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"{path}: cannot decode image (corrupt, truncated or not an image)")
            yield index, index / (rate or FOLDER_RATE), bgr, str(path)

    return _Frames(frames(), rate, step, len(source.images), lambda: len(source.images))


def _crop_box(src: tuple[int, int], dst: tuple[int, int], crop: bool) -> tuple[int, int, int, int]:
    """``(x0, y0, w, h)`` of the centre cut of a ``src = (H, W)`` frame to the aspect of ``dst`` (all of it without crop)."""
    height, width = src
    if not crop:
        return 0, 0, width, height
    if width * dst[0] > height * dst[1]:  # wider than the target: cut the sides
        w = max(1, round(height * dst[1] / dst[0]))
        return (width - w) // 2, 0, w, height
    h = max(1, round(width * dst[0] / dst[1]))
    return 0, (height - h) // 2, width, h


# --------------------------------------------------------------------------------------- cache


def read_fingerprint(root: str | Path) -> str | None:
    """The fingerprint in ``root/fingerprint.txt``, or None when there is none (not prepared)."""
    path = Path(root) / FINGERPRINT_FILE
    return path.read_text().strip() if path.is_file() else None


def _is_placeholder(root: Path) -> bool:
    """Whether ``root`` is empty or holds only the empty ``sequences/`` a :class:`FolderDataModule` makes."""
    entries = list(root.iterdir())
    return not entries or (len(entries) == 1 and entries[0].name == "sequences" and entries[0].is_dir()
                           and not any(entries[0].iterdir()))


def _remove_stale_partials(root: Path) -> None:
    for partial in root.parent.glob(f".{root.name}.partial-*"):
        try:
            os.kill(int(partial.name.rsplit(".partial-", 1)[1].split("-")[0]), 0)
        except ProcessLookupError:
            shutil.rmtree(partial, ignore_errors=True)
        except (ValueError, PermissionError, IndexError):
            continue


def prepare_folder(
    source: FolderSource, size: tuple[int, int], cache_dir: str | Path, progress: bool = False
) -> Path:
    """The cache root of ``source`` at ``size = (H, W)`` under ``cache_dir``, built first unless its
    ``fingerprint.txt`` matches.

    Raises:
        ValueError: bad input found while decoding (an undecodable frame, images of mixed sizes, fewer
            than 3 frames kept, a poses file whose length is not the source's frame count), or a
            ``root`` that exists and is no folder cache.
    """
    size = (int(size[0]), int(size[1]))
    root = source.cache_root(cache_dir, size)
    fingerprint = source.fingerprint(size)
    if read_fingerprint(root) == fingerprint:
        return root
    if root.exists() and read_fingerprint(root) is None and not (root.is_dir() and _is_placeholder(root)):
        raise ValueError(f"{root}: exists and is not a fusionvo folder cache (no {FINGERPRINT_FILE}); move it away "
                         f"or set another data.cache_dir")
    root.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_partials(root)
    tmp = root.parent / f".{root.name}.partial-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        _write_cache(source, size, tmp, fingerprint, progress)
        replace_dir(tmp, root, same=lambda old, new: read_fingerprint(old) == read_fingerprint(new))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return root


def _write_cache(source: FolderSource, size: tuple[int, int], tmp: Path, fingerprint: str, progress: bool) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    frames = _video_frames(source) if source.is_video else _image_frames(source)
    image_dir = tmp / "sequences" / SEQUENCE / "image_2"
    image_dir.mkdir(parents=True)
    kept: list[int] = []
    times: list[float] = []
    first: tuple[tuple[int, int], str] | None = None
    box = (0, 0, 0, 0)
    columns = (TextColumn(f"preparing {source.path.name}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, disable=not progress, transient=True) as bar:
        task = bar.add_task("prepare", total=frames.total)
        for index, stamp, bgr, name in frames.frames:
            shape = bgr.shape[:2]
            if first is None:
                first, box = (shape, name), _crop_box(shape, size, source.crop)
            elif shape != first[0]:
                raise ValueError(f"{name}: {shape[1]}×{shape[0]} but {first[1]} is {first[0][1]}×{first[0][0]}; "
                                 f"every frame of data.source must have one size")
            x0, y0, w, h = box
            out = resize_image(bgr[y0:y0 + h, x0:x0 + w], size)
            path = image_dir / f"{len(kept):06d}.png"
            if not cv2.imwrite(str(path), out):
                raise OSError(f"{path}: could not be written")
            kept.append(index)
            times.append(stamp)
            bar.update(task, completed=frames.counted())
    num_source = frames.counted()
    if first is None:
        raise ValueError(f"data.source={source.path}: no frame could be decoded (an empty or corrupt video)")
    if len(kept) < MIN_IMAGES:
        raise ValueError(f"data.source={source.path}: {len(kept)} of {num_source} frames kept"
                         f"{f' at data.fps={source.fps:g}' if source.fps else ''}; expected at least {MIN_IMAGES}")
    if not (np.isfinite(times).all() and (np.diff(times) > 0).all()):  # no usable timestamps: index / rate
        times = [index / (frames.rate or FOLDER_RATE) for index in kept]
    source_size = first[0]
    x0, y0, w, h = box
    K_source = source.intrinsics.matrix(source_size)
    K_cut = K_source.copy()
    K_cut[0, 2] -= x0
    K_cut[1, 2] -= y0
    K = scale_intrinsics(K_cut, (h, w), size)
    P2 = np.concatenate([K, np.zeros((3, 1))], axis=1)
    seq_dir = tmp / "sequences" / SEQUENCE
    atomic_write_text(seq_dir / "calib.txt", "P2: " + " ".join(f"{v:.12e}" for v in P2.ravel()) + "\n")
    atomic_write_text(seq_dir / "times.txt", "".join(f"{t:.9e}\n" for t in times))
    if source.poses is not None:
        poses = read_poses(source.poses)
        if len(poses) != num_source:
            raise ValueError(f"data.poses={source.poses}: {len(poses)} poses but data.source has {num_source} "
                             f"frames; expected one line a source frame (before data.fps subsampling)")
        atomic_write_text(tmp / "poses" / f"{SEQUENCE}.txt",
                          "".join(" ".join(f"{v:.9e}" for v in P[:3].ravel()) + "\n" for P in poses[kept]))
    record = {
        "source": str(source.path), "kind": "video" if source.is_video else "images",
        "source_size": list(source_size), "crop_box": [x0, y0, w, h], "size": list(size),
        "source_rate": frames.rate, "step": frames.step, "source_frames": num_source, "frames": kept,
        "intrinsics": source.intrinsics.content(), "K_source": K_source.tolist(), "K": K.tolist(),
        "poses": None if source.poses is None else str(source.poses),
    }
    if not source.is_video:
        record["files"] = [source.images[i].name for i in kept]
    atomic_write_text(tmp / "source.json", json.dumps(record, indent=1) + "\n")
    atomic_write_text(tmp / FINGERPRINT_FILE, fingerprint + "\n")
    log.info("prepared %d of %d frames of %s at %dx%d (every %d-th) into %s", len(kept), num_source,
             source.path, *size, frames.step, tmp.name)


# ---------------------------------------------------------------------------------- datamodule


class FrameRange(FrameReader):
    """Frames ``start … stop − 1`` of a :class:`~fusionvo.data.kitti.FrameReader`, numbered from 0.

    Shares the full reader's in-memory cache: filling either fills the full sequence once.
    """

    def __init__(self, full: FrameReader, start: int, stop: int) -> None:
        seq = full.sequence
        self.full, self.start = full, start
        self.sequence = dataclasses.replace(
            seq, image_paths=seq.image_paths[start:stop],
            poses=None if seq.poses is None else seq.poses[start:stop],
            depth_paths=None if seq.depth_paths is None else seq.depth_paths[start:stop],
        )
        self.size, self.K = full.size, full.K
        self._images = self._depths = None

    def image(self, index: int) -> np.ndarray:
        return self.full.image(self.start + index)

    def depth(self, index: int) -> np.ndarray:
        return self.full.depth(self.start + index)

    def fill_cache(self, depth: bool, threads: int = 2, advance: Callable[[int], None] | None = None) -> None:
        self.full.fill_cache(depth, threads=threads, advance=advance)

    def cache_todo(self, depth: bool) -> tuple[int, int]:
        return self.full.cache_todo(depth)


class FolderDataModule(KittiOdometryDataModule):
    """A video or image folder (module docstring) → train snippets and val/test pairs.

    ``prepare_data()`` builds the cache (:func:`prepare_folder`); the KITTI reader then reads it as
    sequence ``00``: train its first ``1 − val_fraction``, val the rest (at least 2 frames; 0: no
    validation), test all of it. Without ``poses`` there is no ground truth, hence no odometry metric:
    validation computes the photometric loss, on which ``model.select_on=photometric`` selects.

    Args:
        source: a video file or a folder of images.
        intrinsics: ``{fx, fy, cx, cy}`` | ``{calib}`` | ``{fov_deg}`` (:class:`Intrinsics`).
        fps: target frame rate (None: every frame); source_fps: the source's rate (image folders).
        poses: optional KITTI poses file, one line per source frame (before subsampling).
        crop: cut the centre to the aspect of ``height × width`` before resizing.
        val_fraction: the last part of the frames that validates, in [0, 1).
        cache_dir: where the caches live (one folder per source and settings).
        select_on: what the run's ``model.select_on`` follows with this data (read by the config, not here).
        height, width, and the rest: as :class:`~fusionvo.data.datamodule.KittiOdometryDataModule`.
    """

    def __init__(
        self,
        source: str | Path,
        intrinsics: Mapping[str, Any] | None = None,
        fps: float | None = None,
        source_fps: float | None = None,
        poses: str | Path | None = None,
        crop: bool = False,
        val_fraction: float = 0.1,
        cache_dir: str | Path = "data/folder_cache",
        select_on: str = "photometric",
        height: int = 192,
        width: int = 320,
        **kwargs: Any,
    ) -> None:
        for key, value in (("height", height), ("width", width)):
            RULES[f"data.{key}"](value)
        fraction = _number("data.val_fraction", val_fraction, positive=False)
        if fraction is None or not 0 <= fraction < 1:
            raise ValueError(f"data.val_fraction={val_fraction!r}: expected a number in [0, 1)")
        self.folder = FolderSource.from_config(source, intrinsics, fps, source_fps, poses, crop)
        self.val_fraction = fraction
        self.cache_dir = Path(cache_dir).expanduser().absolute()
        self.select_on = select_on
        size = (height, width)
        self.fingerprint = self.folder.fingerprint(size)
        root = self.folder.cache_root(self.cache_dir, size)
        if not root.exists():  # the KITTI module checks for <root>/sequences; prepare_data() fills it
            (root / "sequences").mkdir(parents=True, exist_ok=True)
        super().__init__(root=root, height=height, width=width, **kwargs)
        self._full: FrameReader | None = None

    def prepare_data(self) -> None:
        """Build the cache unless it is there (rank 0 per node, Lightning semantics)."""
        with self._counted():
            prepare_folder(self.folder, self.size, self.cache_dir, progress=self.trainer is not None)

    def split_range(self, split: str, num_frames: int) -> tuple[int, int]:
        """``(start, stop)`` frames of ``split`` in a sequence of ``num_frames``.

        Raises:
            ValueError: ``val_fraction`` leaves fewer than 3 training frames.
        """
        num_val = 0 if self.val_fraction == 0 else max(MIN_FRAMES["val"], round(num_frames * self.val_fraction))
        num_train = num_frames - num_val
        if num_train < MIN_FRAMES["train"]:
            raise ValueError(
                f"data.val_fraction={self.val_fraction:g}: {num_train} of the {num_frames} frames of {self.folder.path} "
                f"left to train on, expected at least {MIN_FRAMES['train']}; lower it or keep more frames (data.fps)"
            )
        return {"train": (0, num_train), "val": (num_train, num_frames), "test": (0, num_frames)}[split]

    def split_names(self, split: str) -> list[str]:
        if split not in SPLITS:
            return super().split_names(split)  # raises, naming the splits
        return [] if split == "val" and self.val_fraction == 0 else [SEQUENCE]

    def _load_split(self, split: str) -> list[FrameReader]:
        if split in self._split_readers:
            return self._split_readers[split]
        if not self.split_names(split):
            self._split_readers[split] = []
            return []
        if read_fingerprint(self.root) != self.fingerprint:
            raise FileNotFoundError(
                f"{self.root}: the cache of data.source={self.folder.path} is not prepared yet; call prepare_data() "
                f"first (Lightning does before setup())"
            )
        if self._full is None:
            self._full = FrameReader(load_sequence(self.root, SEQUENCE), self.size)
        start, stop = self.split_range(split, len(self._full))
        reader = self._full if (start, stop) == (0, len(self._full)) else FrameRange(self._full, start, stop)
        self._split_readers[split] = [reader]
        return self._split_readers[split]
