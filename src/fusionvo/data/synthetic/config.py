"""Generator configuration, validation, fingerprint and camera intrinsics."""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

# Bump whenever a change to the generator changes its output for the same config.
GENERATOR_VERSION = 4

# KITTI odometry seq 00, P2 (left colour camera) at its native 1241x376.
KITTI_FX, KITTI_FY = 718.856, 718.856
KITTI_CX, KITTI_CY = 607.1928, 185.2157
KITTI_WIDTH, KITTI_HEIGHT = 1241, 376

# Fields that change how the set is produced but not a single byte of it.
_NON_CONTENT_FIELDS = ("workers",)
# Fields added after sets were fingerprinted: left out of the content at their default, so those sets keep theirs.
_OPTIONAL_FIELDS = {"sequence_frames": None, "first_sequence": 0}


@dataclass
class SyntheticConfig:
    """Everything that decides the synthetic dataset; every field is a plain type (Hydra-friendly).

    Sequences are numbered ``00 ..`` (from ``first_sequence``): ``num_train`` training ones, then ``num_val``
    validation, then ``num_test`` test ones. Each has a length drawn uniformly from ``frames = (min, max)``,
    or the one ``sequence_frames`` gives it.
    """

    height: int = 96
    width: int = 320
    num_train: int = 8
    num_val: int = 1
    num_test: int = 2
    frames: tuple[int, int] = (300, 500)
    seed: int = 0
    # Anti-aliasing: supersample x supersample rays per pixel (box filtered). Textures are also
    # band-limited by pixel footprint, so 1 is usable, 2 removes edge shimmer.
    supersample: int = 2
    # Hard cases (over-exposure, low light + sensor noise, repetitive texture), per sequence:
    # every test sequence (hard_test), the validation one (hard_val) and every
    # ``hard_train_every``-th training sequence starting with 01 (0 = none). ``hard_cases``
    # switches all of them off at once.
    hard_cases: bool = True
    hard_train_every: int = 2
    hard_val: bool = False
    hard_test: bool = True
    overexposure: bool = True
    low_light: bool = True
    repetitive: bool = True
    # Fraction of a hard sequence's frames covered by each kind of hard section.
    hard_fraction: float = 0.15
    # Motion: metres per frame at 10 Hz (KITTI drives at 0.5-1.5 m per frame).
    speed_min: float = 0.6
    speed_max: float = 1.4
    camera_height: float = 1.65
    fps: float = 10.0
    # Longest ray distance in metres; further geometry is sky (depth 0).
    max_distance: float = 200.0
    png_compression: int = 3
    workers: int = 2
    # Frames of each sequence in order, instead of draws from ``frames`` (the writer renders sequence i
    # from :func:`sequence_config`: ``frames`` pinned to entry i).
    sequence_frames: tuple[int, ...] | None = None
    # Number of the first sequence's name: a set of its own (the held-out drives) starts beyond 99.
    first_sequence: int = 0
    version: int = GENERATOR_VERSION

    def __post_init__(self) -> None:
        # OmegaConf hands lists back for tuple fields.
        self.frames = tuple(int(f) for f in self.frames)  # type: ignore[assignment]
        if self.sequence_frames is not None:
            self.sequence_frames = tuple(int(f) for f in self.sequence_frames)
        validate_config(self)

    @property
    def num_sequences(self) -> int:
        return self.num_train + self.num_val + self.num_test


def validate_config(cfg: SyntheticConfig) -> None:
    """Raise ValueError naming the field, value and expectation for any bad config value."""

    def fail(name: str, expected: str) -> None:
        raise ValueError(f"SyntheticConfig.{name}={getattr(cfg, name)!r}: expected {expected}")

    if cfg.version != GENERATOR_VERSION:
        fail("version", f"{GENERATOR_VERSION} (this generator cannot reproduce other versions)")
    for name in ("height", "width"):
        if not isinstance(getattr(cfg, name), int) or getattr(cfg, name) < 16:
            fail(name, "an integer >= 16 pixels")
    if cfg.height % 32 or cfg.width % 32:
        warnings.warn(
            f"SyntheticConfig: image size {cfg.height}x{cfg.width} is not divisible by 32; "
            "the networks need H and W divisible by 32",
            stacklevel=3,
        )
    for name in ("num_train", "num_val", "num_test"):
        if getattr(cfg, name) < 0:
            fail(name, "a count >= 0")
    if cfg.num_sequences < 1:
        fail("num_train", "at least one sequence in total (num_train + num_val + num_test >= 1)")
    if cfg.num_sequences > 100:
        fail("num_train", "at most 100 sequences in total (two-digit KITTI sequence names)")
    if len(cfg.frames) != 2 or not 2 <= cfg.frames[0] <= cfg.frames[1]:
        fail("frames", "(min, max) with 2 <= min <= max")
    if cfg.frames[1] > 999_999:
        fail("frames", "at most 999999 frames (six-digit file names)")
    if cfg.sequence_frames is not None and (
        len(cfg.sequence_frames) != cfg.num_sequences or not all(2 <= f <= 999_999 for f in cfg.sequence_frames)
    ):
        fail("sequence_frames", f"null or {cfg.num_sequences} frame counts (one per sequence), each in 2..999999")
    if not 0 <= cfg.first_sequence <= 1000 - cfg.num_sequences:
        fail("first_sequence", f"an integer in 0..{1000 - cfg.num_sequences} (names of at most three digits)")
    if cfg.supersample < 1 or cfg.supersample > 4:
        fail("supersample", "an integer in 1..4")
    if cfg.hard_train_every < 0:
        fail("hard_train_every", ">= 0 (0 = no hard training sequences)")
    if not 0.0 <= cfg.hard_fraction <= 0.3:
        fail("hard_fraction", "a fraction in [0, 0.3] (the rest of a sequence stays normal)")
    if not 0.1 <= cfg.speed_min <= cfg.speed_max <= 3.0:
        fail("speed_min", "0.1 <= speed_min <= speed_max <= 3.0 metres per frame")
    if not 0.5 <= cfg.camera_height <= 5.0:
        fail("camera_height", "metres in [0.5, 5]")
    if cfg.fps <= 0:
        fail("fps", "> 0")
    if not 20.0 <= cfg.max_distance <= 255.0:
        fail("max_distance", "metres in [20, 255] (16-bit depth PNGs hold at most 255.996 m)")
    if not 0 <= cfg.png_compression <= 9:
        fail("png_compression", "an integer in 0..9")
    if cfg.workers < 1:
        fail("workers", ">= 1 process")


def config_content(cfg: SyntheticConfig) -> dict:
    """The config fields that decide the output, as a JSON-ready dict."""
    content = asdict(cfg)
    for name in _NON_CONTENT_FIELDS:
        content.pop(name)
    for name, default in _OPTIONAL_FIELDS.items():
        if content[name] == default:
            content.pop(name)
        elif isinstance(content[name], tuple):
            content[name] = list(content[name])
    content["frames"] = list(cfg.frames)
    return content


def dataset_fingerprint(cfg: SyntheticConfig) -> str:
    """A stable hex hash of everything that decides the generated bytes (config + generator version)."""
    payload = json.dumps({"generator_version": GENERATOR_VERSION, **config_content(cfg)}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def config_field_names() -> list[str]:
    return [f.name for f in fields(SyntheticConfig)]


def intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI P2 intrinsics scaled to an image of ``height x width`` pixels (as the loaders scale them).

    Returns:
        K: (3, 3) float64, pixels.
    """
    sx, sy = width / KITTI_WIDTH, height / KITTI_HEIGHT
    return np.array(
        [[KITTI_FX * sx, 0.0, KITTI_CX * sx], [0.0, KITTI_FY * sy, KITTI_CY * sy], [0.0, 0.0, 1.0]]
    )


def sequence_dir_name(cfg: SyntheticConfig, index: int) -> str:
    """Name of sequence ``index`` (0-based within the set): ``00``, ``01``, .. from ``first_sequence``."""
    return f"{cfg.first_sequence + index:02d}"


def sequence_config(cfg: SyntheticConfig, index: int) -> SyntheticConfig:
    """The config sequence ``index`` is planned and rendered from: ``cfg`` itself, or with ``frames``
    pinned to ``(n, n)`` for its ``sequence_frames`` entry n (the length draw then gives n)."""
    if cfg.sequence_frames is None:
        return cfg
    n = cfg.sequence_frames[index]
    with warnings.catch_warnings():  # ``cfg`` already warned about its image size
        warnings.simplefilter("ignore")
        return replace(cfg, frames=(n, n), sequence_frames=None)


def split_names(cfg: SyntheticConfig) -> dict[str, list[str]]:
    """Sequence names per split: training first, then validation, then test (``00``, ``01``, ..)."""
    names = [sequence_dir_name(cfg, i) for i in range(cfg.num_sequences)]
    a, b = cfg.num_train, cfg.num_train + cfg.num_val
    return {"train": names[:a], "val": names[a:b], "test": names[b:]}


def is_hard_sequence(cfg: SyntheticConfig, index: int) -> bool:
    """Whether sequence ``index`` gets hard sections (exposure, low light, repetitive texture)."""
    if not cfg.hard_cases:
        return False
    if index < cfg.num_train:
        return cfg.hard_train_every > 0 and index % cfg.hard_train_every == 1 % cfg.hard_train_every
    if index < cfg.num_train + cfg.num_val:
        return cfg.hard_val
    return cfg.hard_test
