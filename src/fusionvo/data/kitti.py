"""KITTI odometry layout reader (serves real KITTI and the synthetic set alike).

Layout under ``root``::

    sequences/NN/image_2/000000.png …   8-bit colour frames, numbered 0 … N-1 without gaps
    sequences/NN/calib.txt              ``P2: 12 numbers`` (the left colour camera)
    sequences/NN/depth/000000.png …     optional, 16-bit single-channel PNG, metres × 256, 0 = invalid
    poses/NN.txt                        optional, camera-to-world 3×4 row-major, one line a frame

Everything that can be checked without decoding an image is checked when a sequence is loaded
(:func:`load_sequence`): folders, calibration, frame numbering, PNG headers (size, bit depth),
pose and depth counts. A frame that fails to decode raises at read time, naming the file.

Pixel convention (the one of :mod:`fusionvo.geometry` and of ``cv2.resize``): integer pixel
coordinates are pixel centres, the image spans ``[-0.5, W - 0.5]``. Resizing by ``s`` maps
``u ↦ (u + 0.5)·s − 0.5``, so ``fx ↦ s·fx`` and ``cx ↦ (cx + 0.5)·s − 0.5`` (:func:`scale_intrinsics`).
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from fusionvo.data.augment import AugmentConfig, flip_intrinsics, sample_augmentation
from fusionvo.trajectory import load_kitti_poses

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FRAME_NAME = re.compile(r"^(\d+)\.png$")
DEPTH_SCALE = 256.0  # KITTI depth PNGs store metres × 256


@dataclass(frozen=True)
class PngHeader:
    """The fields of a PNG's IHDR chunk that the reader validates."""

    width: int
    height: int
    bit_depth: int
    color_type: int  # 0 grey, 2 RGB, 3 palette, 4 grey+alpha, 6 RGBA


def read_png_header(path: Path) -> PngHeader:
    """Parse a PNG's signature and IHDR chunk (the first 26 bytes) without decoding the image.

    Raises:
        ValueError: the file is not a PNG or its header is truncated.
    """
    with open(path, "rb") as f:
        head = f.read(26)
    if len(head) < 26 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a valid PNG file (bad signature or IHDR header; truncated or corrupt?)")
    width, height, bit_depth, color_type = struct.unpack(">IIBB", head[16:26])
    if width == 0 or height == 0:
        raise ValueError(f"{path}: PNG header gives an empty image ({width}×{height})")
    return PngHeader(width, height, bit_depth, color_type)


def read_calib_p2(path: Path) -> np.ndarray:
    """The ``P2`` projection matrix of a KITTI ``calib.txt``.

    Returns:
        (3, 4) float64.

    Raises:
        FileNotFoundError: no calib.txt. ValueError: no ``P2:`` row, or it does not hold 12 numbers.
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: calibration file not found (expected a KITTI calib.txt with a P2 row)")
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        key, sep, values = line.partition(":")
        if not sep or key.strip() != "P2":
            continue
        try:
            numbers = [float(v) for v in values.split()]
        except ValueError as err:
            raise ValueError(f"{path}:{line_no}: P2 row holds a non-number ({err})") from None
        if len(numbers) != 12:
            raise ValueError(f"{path}:{line_no}: P2 row has {len(numbers)} numbers, expected 12 (3×4 row-major)")
        return np.asarray(numbers, dtype=np.float64).reshape(3, 4)
    raise ValueError(f"{path}: no 'P2:' row (expected 'P2: ' followed by 12 numbers, KITTI format)")


def read_poses(path: Path) -> np.ndarray:
    """Ground-truth camera-to-world poses of a KITTI ``poses/NN.txt``: line k is frame k.

    Parsed by :func:`fusionvo.trajectory.load_kitti_poses` (its errors name the file and line); the
    indexed 13-number form is for predictions that skip frames, not for a dataset's ground truth.

    Returns:
        (N, 4, 4) float64.
    """
    poses, frame_ids = load_kitti_poses(path)
    if frame_ids is not None:
        raise ValueError(f"{path}: ground-truth poses must be 12 numbers a line (line k = frame k), got 13")
    return poses


def scale_intrinsics(K: np.ndarray, src_size: tuple[int, int], dst_size: tuple[int, int]) -> np.ndarray:
    """Intrinsics of an image resized from ``src_size`` to ``dst_size`` (both ``(H, W)``).

    Pixel-centre convention, as ``cv2.resize`` samples: ``f ↦ s·f``, ``c ↦ (c + 0.5)·s − 0.5``.

    Args:
        K: (3, 3) intrinsics for ``src_size``.

    Returns:
        (3, 3) float64 intrinsics for ``dst_size``.
    """
    sy, sx = dst_size[0] / src_size[0], dst_size[1] / src_size[1]
    out = np.array(K, dtype=np.float64, copy=True)
    out[0, :] *= sx  # fx, skew, cx
    out[1, :] *= sy  # fy, cy
    out[0, 2] += 0.5 * sx - 0.5
    out[1, 2] += 0.5 * sy - 0.5
    return out


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``(H0, W0, C)`` to ``size = (H, W)``: area averaging to shrink, bilinear to enlarge."""
    height, width = size
    if image.shape[:2] == (height, width):
        return image
    shrink = height <= image.shape[0] and width <= image.shape[1]
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def read_image(path: Path, size: tuple[int, int]) -> np.ndarray:
    """Decode a colour PNG as RGB and resize it.

    Returns:
        (H, W, 3) uint8 RGB.

    Raises:
        ValueError: the file cannot be decoded (never a black frame).
    """
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: cannot decode image (corrupt, truncated or not a PNG)")
    return resize_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size)


def read_depth(path: Path, size: tuple[int, int]) -> np.ndarray:
    """Decode a 16-bit depth PNG (metres × 256, 0 = invalid) and resize it with nearest neighbour.

    Returns:
        (H, W) float32 metres.
    """
    return read_depth_raw(path, size).astype(np.float32) / DEPTH_SCALE


def read_depth_raw(path: Path, size: tuple[int, int]) -> np.ndarray:
    """:func:`read_depth` before the conversion to metres: (H, W) uint16, metres × 256."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"{path}: cannot decode depth map (corrupt, truncated or not a PNG)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ValueError(f"{path}: depth map is {raw.dtype} with shape {raw.shape}, expected 16-bit single channel")
    height, width = size
    if raw.shape != (height, width):
        # nearest, centre-aligned (INTER_NEAREST_EXACT) so it matches the images' pixel grid
        raw = cv2.resize(raw, (width, height), interpolation=cv2.INTER_NEAREST_EXACT)
    return raw


def list_frames(folder: Path) -> list[Path]:
    """The ``NNNNNN.png`` frames of a folder, checked to be numbered 0 … N-1 without gaps."""
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: frame folder not found")
    numbered = []
    for path in folder.iterdir():
        match = FRAME_NAME.match(path.name)
        if match:
            numbered.append((int(match.group(1)), path))
    if not numbered:
        raise FileNotFoundError(f"{folder}: no frames found (expected 000000.png, 000001.png, …)")
    numbered.sort()
    for expected, (number, path) in enumerate(numbered):
        if number != expected:
            raise FileNotFoundError(
                f"{folder}: frame {expected:06d}.png is missing (found {path.name} next; frames must be "
                f"numbered 0 … N-1 without gaps)"
            )
    return [path for _, path in numbered]


def check_headers(
    paths: Sequence[Path], what: str, accept: Callable[[PngHeader], bool], expected: str
) -> tuple[int, int]:
    """Check that every PNG has an acceptable header and all share one size; returns ``(H, W)``."""
    first = read_png_header(paths[0])
    for path in paths:
        header = read_png_header(path)
        if not accept(header):
            raise ValueError(
                f"{path}: {what} is a {header.bit_depth}-bit PNG of colour type {header.color_type}, "
                f"expected {expected}"
            )
        if (header.width, header.height) != (first.width, first.height):
            raise ValueError(
                f"{path}: {what} is {header.width}×{header.height} but {paths[0].name} of the same sequence is "
                f"{first.width}×{first.height}; all frames of a sequence must have one size"
            )
    return first.height, first.width


@dataclass(frozen=True)
class KittiSequence:
    """One validated sequence: file lists, calibration and (optional) ground truth at the stored size."""

    name: str
    folder: Path
    image_paths: tuple[Path, ...]
    image_size: tuple[int, int]  # (H0, W0) as stored
    K: np.ndarray  # (3, 3) float64 from P2, for image_size
    poses: np.ndarray | None  # (N, 4, 4) camera-to-world, or None without poses/NN.txt
    depth_paths: tuple[Path, ...] | None  # one per frame, or None without depth/

    def __len__(self) -> int:
        return len(self.image_paths)


def check_root(root: Path) -> Path:
    """Check that ``root`` is a dataset root holding ``sequences/``."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: dataset root not found (expected a KITTI odometry layout: <root>/sequences/NN)")
    if not (root / "sequences").is_dir():
        raise FileNotFoundError(f"{root / 'sequences'}: folder not found (expected a KITTI odometry layout under {root})")
    return root


def load_sequence(root: Path, name: str) -> KittiSequence:
    """Find and validate sequence ``name`` under ``root`` (see the module docstring for the layout).

    Raises:
        FileNotFoundError: a missing folder, calib.txt or frame. ValueError: inconsistent content.
    """
    root = Path(root)
    folder = root / "sequences" / name
    if not folder.is_dir():
        found = sorted(p.name for p in (root / "sequences").iterdir()) if (root / "sequences").is_dir() else []
        raise FileNotFoundError(
            f"{folder}: sequence folder not found (expected KITTI layout <root>/sequences/{name}/image_2; "
            f"sequences present: {found or 'none'})"
        )
    image_paths = list_frames(folder / "image_2")
    image_size = check_headers(
        image_paths, "frame", lambda h: h.bit_depth == 8 and h.color_type in (0, 2, 3, 6), "an 8-bit image"
    )
    K = read_calib_p2(folder / "calib.txt")[:, :3]

    poses = None
    pose_path = root / "poses" / f"{name}.txt"
    if pose_path.is_file():
        poses = read_poses(pose_path)
        if len(poses) != len(image_paths):
            raise ValueError(
                f"{pose_path}: {len(poses)} poses but {len(image_paths)} frames in {folder / 'image_2'}; "
                f"expected one pose line per frame"
            )

    depth_paths = None
    if (folder / "depth").is_dir():
        depth_paths = list_frames(folder / "depth")
        if len(depth_paths) != len(image_paths):
            raise ValueError(
                f"{folder / 'depth'}: {len(depth_paths)} depth maps but {len(image_paths)} frames; expected one "
                f"per frame"
            )
        check_headers(
            depth_paths, "depth map", lambda h: h.bit_depth == 16 and h.color_type == 0,
            "a 16-bit single-channel PNG (metres × 256)",
        )
    return KittiSequence(
        name=name,
        folder=folder,
        image_paths=tuple(image_paths),
        image_size=image_size,
        K=K,
        poses=poses,
        depth_paths=None if depth_paths is None else tuple(depth_paths),
    )


class FrameReader:
    """Reads the frames of one sequence at ``size = (H, W)``, optionally from an in-memory cache.

    The cache holds the decoded, resized uint8 frames (and depth maps) of the whole sequence; it is
    filled by :meth:`fill_cache` in the main process, so forked DataLoader workers share it.
    """

    def __init__(self, sequence: KittiSequence, size: tuple[int, int]) -> None:
        self.sequence = sequence
        self.size = size
        self.K = scale_intrinsics(sequence.K, sequence.image_size, size).astype(np.float32)
        self._images: np.ndarray | None = None  # (N, H, W, 3) uint8 when cached
        self._depths: np.ndarray | None = None  # (N, H, W) uint16 (metres × 256) when cached

    def __len__(self) -> int:
        return len(self.sequence)

    @property
    def has_depth(self) -> bool:
        return self.sequence.depth_paths is not None

    def image(self, index: int) -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 RGB."""
        if self._images is not None:
            return self._images[index]
        return read_image(self.sequence.image_paths[index], self.size)

    def depth(self, index: int) -> np.ndarray:
        """Ground-truth depth of frame ``index`` as (H, W) float32 metres (0 = invalid)."""
        if self.sequence.depth_paths is None:
            raise ValueError(f"{self.sequence.folder}: no depth/ folder, so no ground-truth depth")
        if self._depths is not None:
            return self._depths[index].astype(np.float32) / DEPTH_SCALE
        return read_depth(self.sequence.depth_paths[index], self.size)

    def fill_cache(self, depth: bool, threads: int = 2, advance: Callable[[int], None] | None = None) -> None:
        """Decode every frame (and depth map when ``depth``) once into memory; refills nothing already held.

        Args:
            threads: decoding threads (cv2 releases the GIL while decoding).
            advance: called with the number of frames done, for a progress bar.
        """
        height, width = self.size
        images = None if self._images is not None else np.empty((len(self), height, width, 3), np.uint8)
        want_depth = depth and self.has_depth and self._depths is None
        depths = np.empty((len(self), height, width), np.uint16) if want_depth else None
        if images is None and depths is None:
            return

        def load(index: int) -> None:
            if images is not None:
                images[index] = read_image(self.sequence.image_paths[index], self.size)
            if depths is not None:
                depths[index] = read_depth_raw(self.sequence.depth_paths[index], self.size)

        with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
            for _ in pool.map(load, range(len(self))):
                if advance is not None:
                    advance(1)
        if images is not None:
            self._images = images
        if depths is not None:
            self._depths = depths

    def cache_todo(self, depth: bool) -> tuple[int, int]:
        """(frames to decode, bytes to allocate) for :meth:`fill_cache` with ``depth``."""
        height, width = self.size
        images = self._images is None
        depths = depth and self.has_depth and self._depths is None
        per_frame = height * width * (3 * images + 2 * depths)
        return (len(self) if images or depths else 0), per_frame * len(self)


def _to_tensor(frames: np.ndarray) -> torch.Tensor:
    """(F, H, W, 3) uint8 → (F, 3, H, W) float32 in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)


class SnippetDataset(Dataset):
    """Training snippets (t−s, t, t+s) for every t with both neighbours, over several sequences.

    ``stride`` is ``s`` (1: consecutive frames). A longer baseline gives the photometric loss more
    than a pixel of flow near the image centre at small resolutions (~1 m per frame at 64×192).
    ``with_depth`` adds ``depth_gt`` ``(3, 1, H, W)`` metres of the three frames (0 = invalid), flipped
    with them (the ``depth_source=ground_truth`` oracle).

    ``dataset[i]`` and ``dataset[(i, epoch)]`` (what :class:`~fusionvo.data.datamodule.SnippetSampler`
    yields) give snippet ``i`` with the augmentation drawn for ``(seed, epoch, i)``; the colour
    jitter is only drawn here (``color_jitter``, ``jitter_order``) and applied batched on the device.

    Item: ``frames`` (3, 3, H, W) float32 un-jittered (flipped when ``flipped``), ``K`` (3, 3),
    ``seq`` str, ``seq_id`` (position of the sequence in ``readers``), ``index`` (t), ``flipped``,
    ``color_jitter`` (4,), ``jitter_order`` (4,) long.
    """

    def __init__(
        self,
        readers: Sequence[FrameReader],
        augment: AugmentConfig | None = None,
        seed: int = 0,
        stride: int = 1,
        with_depth: bool = False,
    ) -> None:
        if not isinstance(stride, int) or isinstance(stride, bool) or stride < 1:
            raise ValueError(f"data.frame_stride={stride!r}: expected an integer >= 1")
        self.readers = list(readers)
        self.augment = augment if augment is not None else AugmentConfig(color_jitter=False, flip=False)
        self.seed = seed
        self.stride = stride
        self.with_depth = with_depth
        if with_depth:
            _require_depth(self.readers, "data.train_depth=true")
        self.items = [(r, t) for r, reader in enumerate(self.readers) for t in range(stride, len(reader) - stride)]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        index, epoch = key if isinstance(key, tuple) else (key, 0)
        r, t = self.items[index]
        reader = self.readers[r]
        aug = sample_augmentation(self.augment, self.seed, epoch, index)
        offsets = (-self.stride, 0, self.stride)
        frames = np.stack([reader.image(t + offset) for offset in offsets])  # (3, H, W, 3) uint8
        depth = np.stack([reader.depth(t + offset) for offset in offsets]) if self.with_depth else None
        K = reader.K
        if aug.flip:
            frames = frames[:, :, ::-1]
            depth = depth[:, :, ::-1] if depth is not None else None
            K = flip_intrinsics(K, reader.size[1])
        item = {
            "frames": _to_tensor(frames),
            "K": torch.from_numpy(np.ascontiguousarray(K, dtype=np.float32)),
            "seq": reader.sequence.name,
            "seq_id": r,
            "index": t,
            "flipped": aug.flip,
            "color_jitter": torch.tensor(aug.jitter, dtype=torch.float32),
            "jitter_order": torch.tensor(aug.order, dtype=torch.long),
        }
        if depth is not None:
            item["depth_gt"] = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[:, None]
        return item


class PairDataset(Dataset):
    """Evaluation pairs (t, t+1) for t = 0 … N−2 of each sequence, in frame order.

    Item: ``frames`` (2, 3, H, W) float32, ``K`` (3, 3), ``seq``, ``seq_id``, ``index`` (t) and, with
    ``with_depth``, ``depth_gt`` (1, H, W) metres of frame t (0 = invalid), and with ``next_depth`` also
    ``depth_gt_next`` (1, H, W) of frame t+1.
    """

    def __init__(self, readers: Sequence[FrameReader], with_depth: bool = False, next_depth: bool = False) -> None:
        self.readers = list(readers)
        self.with_depth = with_depth
        self.next_depth = with_depth and next_depth
        if with_depth:
            _require_depth(self.readers, "with_depth=True")
        self.items = [(r, t) for r, reader in enumerate(self.readers) for t in range(len(reader) - 1)]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        r, t = self.items[index]
        reader = self.readers[r]
        item = {
            "frames": _to_tensor(np.stack([reader.image(t), reader.image(t + 1)])),
            "K": torch.from_numpy(reader.K.copy()),
            "seq": reader.sequence.name,
            "seq_id": r,
            "index": t,
        }
        if self.with_depth:
            item["depth_gt"] = torch.from_numpy(np.array(reader.depth(t), dtype=np.float32))[None]
        if self.next_depth:
            item["depth_gt_next"] = torch.from_numpy(np.array(reader.depth(t + 1), dtype=np.float32))[None]
        return item


def _require_depth(readers: Sequence[FrameReader], what: str) -> None:
    missing = [str(reader.sequence.folder) for reader in readers if not reader.has_depth]
    if missing:
        raise ValueError(f"{what} needs ground-truth depth, but these sequences have no depth/ folder: {missing}")
