"""Portable model checkpoints: the two nets' weights plus the kwargs that rebuild them.

A fusionvo checkpoint is a dict (a Lightning checkpoint written by the training system, or the plain
dict :func:`save_model_checkpoint` writes) with

* ``state_dict``: keys ``depth_net.*`` and ``pose_net.*`` (other prefixes, e.g. ``loss.``, are ignored);
* ``fusionvo_ema`` (optional): a full training checkpoint of a run with ``model.ema_decay`` keeps the
  live weights in ``state_dict`` and the averaged ones, which are the ones evaluated, in
  ``fusionvo_ema["average"]`` (same keys);
* ``fusionvo``: ``{"pose_net": {"name": ..., **kwargs}, "depth_net": {...}, "image_size": [H, W],
  "min_depth": ..., "max_depth": ..., ...}`` (plain Python types only); a plug-in pose net (a class
  outside the registry, docs/extending.md) adds ``"_target_": "package.module.Class"``.

Loading needs neither Lightning nor the training code. Every checkpoint fusionvo reads (``odometry ckpt=``,
``train ckpt_path=``, ``model.depth_init``/``model.pose_init``, the study's start, ``convert``'s inputs,
ImageNet weights, ``resume_interrupted``) goes through :func:`read_checkpoint`: a truncated file, one that
is no checkpoint, another project's or one of the wrong fusion is a :class:`CheckpointError`, one line
naming the file.
"""

from __future__ import annotations

import io
import math
import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import torch
import torch.nn as nn

from fusionvo.geometry import DEPTH_RANGE
from fusionvo.models import POSE_NETS, DepthNet, PoseNet, build_pose_net, pose_net_kwargs, start_from_rgb_pose
from fusionvo.utils.atomic import atomic_write_bytes

META_KEY = "fusionvo"
EMA_KEY = "fusionvo_ema"  # fusionvo.ema.WeightEMA state of a training checkpoint (the evaluated weights)
NET_PREFIXES = ("depth_net.", "pose_net.")
ZIP_MAGIC = b"PK\x03\x04"  # torch.save's format since torch 1.6 is a zip archive
# what a full training checkpoint holds beyond a weights-only one (save_weights_only, best.ckpt)
RESUME_KEYS = ("optimizer_states", "loops", "global_step")


def kept_previous(path: str | Path) -> Path:
    """Where the file a new ``path`` replaces is kept: ``last.ckpt`` -> ``last.prev.ckpt``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


class CheckpointError(ValueError):
    """A file that cannot serve as the checkpoint asked for; the message is one line naming the file."""


def _short(err: BaseException, limit: int = 160) -> str:
    """``err``'s message as a short phrase: its first line, cut at the first sentence when long."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    text = lines[0] if lines else type(err).__name__
    if len(text) > limit and ". " in text:
        text = text.split(". ", 1)[0]
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _torch_load(path: Path, map_location: str | torch.device, mmap: bool, trusted: bool) -> Any:
    try:
        return torch.load(path, map_location=map_location, weights_only=True, mmap=mmap)
    except pickle.UnpicklingError:
        if not trusted:
            raise
        # Lightning checkpoints may carry OmegaConf hyper-parameters, which the safe loader refuses.
        return torch.load(path, map_location=map_location, weights_only=False, mmap=mmap)


def read_checkpoint(
    path: str | Path,
    *,
    expect: Literal["fusionvo", "state_dict", "mapping"] = "fusionvo",
    fusion: str | None = None,
    resume: bool = False,
    label: str | None = None,
    map_location: str | torch.device = "cpu",
    mmap: bool = False,
) -> dict[str, Any]:
    """Load the checkpoint at ``path``: the one reader of every checkpoint fusionvo is given.

    Args:
        expect: ``"fusionvo"``: a fusionvo or Lightning checkpoint with the ``fusionvo`` meta and a
            ``state_dict``; ``"state_dict"``: a ``state_dict`` entry, the meta optional (a start's bare
            state dict); ``"mapping"``: any dict, e.g. a torchvision or MLF-VO release state dict (read
            with the safe loader only, never unpickling arbitrary objects).
        fusion: the fusion the checkpoint's pose net must be (its meta's ``pose_net.name``).
        resume: it must be a full training checkpoint (optimiser and loop state), not a weights-only one.
        label: how errors name the file (default: the path), e.g. ``"model.depth_init='x.ckpt'"``.
        mmap: map the tensors instead of reading them (a cheap look at a big checkpoint).

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: truncated, not a checkpoint, not a fusionvo checkpoint, of another fusion, or
            weights only where ``resume`` needs a resume point; one line naming the file.
    """
    path = Path(path)
    name = label or str(path)
    if not path.is_file():
        raise FileNotFoundError(f"{name}: no such checkpoint file")
    with path.open("rb") as handle:
        head = handle.read(len(ZIP_MAGIC))
    if not head:
        raise CheckpointError(f"{name} is not a checkpoint: the file is empty")
    is_zip = head == ZIP_MAGIC
    try:
        checkpoint = _torch_load(path, map_location, mmap and is_zip, trusted=expect != "mapping")
    except Exception as err:  # noqa: BLE001 - torch.load raises anything from KeyError to RuntimeError
        reason = _short(err)
        if is_zip and ("zip archive" in reason or "central directory" in reason or isinstance(err, EOFError)):
            raise CheckpointError(f"{name} is truncated or not a zip archive (torch.load: {reason})") from None
        if not is_zip:
            reason = f"no torch zip archive (it starts with {head!r}; torch.load: {reason})"
        raise CheckpointError(f"{name} is not a checkpoint: {reason}") from None
    if not isinstance(checkpoint, dict):
        raise CheckpointError(f"{name} is not a checkpoint: it holds a {type(checkpoint).__name__}, not a dict")
    if expect == "mapping":
        return checkpoint
    meta = checkpoint.get(META_KEY)
    if expect == "fusionvo" and not isinstance(meta, Mapping):
        raise CheckpointError(f"{name}: not a fusionvo checkpoint: it has no fusionvo meta (a {META_KEY!r} entry "
                              "with the net kwargs, as save_model_checkpoint and the training system write)")
    if not isinstance(checkpoint.get("state_dict"), Mapping):
        raise CheckpointError(f"{name} has no 'state_dict' entry: not a fusionvo or Lightning checkpoint")
    if fusion is not None:
        if not isinstance(meta, Mapping):
            raise CheckpointError(f"{name} has no fusionvo meta: not a fusionvo checkpoint")
        own = (meta.get("pose_net") or {}).get("name")
        if own != fusion:
            raise CheckpointError(f"{name} is a fusion={own} checkpoint; expected {fusion}")
    if resume and any(key not in checkpoint for key in RESUME_KEYS):
        raise CheckpointError(f"{name} holds weights only (a best.ckpt): it cannot serve as a resume point; "
                              "resume from a last.ckpt")
    return checkpoint


def check_run_checkpoint(path: str | Path, fusion: str, resume: bool) -> None:
    """``train ckpt_path=``, before anything is built: a fusionvo checkpoint of ``fusion`` (``resume``: one
    a fit can go on from, i.e. a ``last.ckpt``), else one :class:`CheckpointError` naming it."""
    read_checkpoint(path, fusion=fusion, resume=resume, label=f"ckpt_path={str(path)!r}", mmap=True)


def _plain(value: Any, where: str) -> Any:
    """Recursively turn mappings/sequences (e.g. OmegaConf containers) into dict/list of plain values."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, str | bytes):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise ValueError(f"checkpoint meta {where} must be a plain value, got {type(value).__name__}: {value!r}")


def build_checkpoint_meta(
    pose_name: str,
    pose_kwargs: Mapping[str, Any],
    depth_kwargs: Mapping[str, Any] | None = None,
    image_size: Sequence[int] | None = None,
    min_depth: float = DEPTH_RANGE[0],
    max_depth: float = DEPTH_RANGE[1],
    pose_target: str | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The ``fusionvo`` entry of a checkpoint.

    ``pose_kwargs`` may omit ``height``/``width`` (taken from ``image_size``); if both are given they must
    agree. ``pretrained`` paths are dropped: the weights come from the checkpoint itself. ``extra``
    entries (e.g. ``source=...``) are stored as they are (plain values only). ``pose_target``: the import
    path of a pose net outside the registry (a plug-in, docs/extending.md), stored as ``_target_``; then
    ``pose_name`` is only its label.
    """
    if pose_target is None and pose_name not in POSE_NETS:
        raise ValueError(f"unknown pose net {pose_name!r}; valid names: {', '.join(POSE_NETS)}")
    pose = _plain(dict(pose_kwargs), "pose_net")
    depth = _plain(dict(depth_kwargs or {}), "depth_net")
    pose.pop("name", None)
    pose.pop("pretrained", None)
    depth.pop("pretrained", None)
    if image_size is None:
        if "height" not in pose or "width" not in pose:
            raise ValueError("build_checkpoint_meta needs image_size or pose_kwargs height and width")
        image_size = (pose["height"], pose["width"])
    size = [int(s) for s in image_size]
    if len(size) != 2:
        raise ValueError(f"image_size must be [H, W], got {list(image_size)}")
    for key, value in zip(("height", "width"), size):
        if pose.setdefault(key, value) != value:
            raise ValueError(f"pose_kwargs {key}={pose[key]} disagrees with image_size {size}")
    for key in pose if pose_target is None else ():
        if key not in pose_net_kwargs(pose_name):
            raise ValueError(f"pose net {pose_name!r} has no option {key!r}")
    target = {} if pose_target is None else {"_target_": pose_target}
    return {
        "pose_net": {"name": pose_name, **target, **pose},
        "depth_net": depth,
        "image_size": size,
        "min_depth": float(min_depth),
        "max_depth": float(max_depth),
        **_plain(extra, "extra"),
    }


def nets_meta(depth_net: nn.Module, pose_net: nn.Module, fusion: str | None = None, **extra: Any) -> dict[str, Any] | None:
    """The checkpoint meta of two ``fusionvo.models`` nets, from the arguments they were built with
    (``init_kwargs``); None for nets that do not record them (e.g. a test's stand-ins). A plug-in pose
    net is recorded by its import path, labelled ``fusion`` (the config's ``fusion.name``)."""
    pose_kwargs = getattr(pose_net, "init_kwargs", None)
    depth_kwargs = getattr(depth_net, "init_kwargs", None)
    if pose_kwargs is None or depth_kwargs is None:
        return None
    cls = type(pose_net)
    if POSE_NETS.get(getattr(cls, "name", "")) is cls:
        return build_checkpoint_meta(pose_name=cls.name, pose_kwargs=pose_kwargs, depth_kwargs=depth_kwargs, **extra)
    label = fusion or getattr(cls, "name", "") or cls.__name__  # a plug-in: its import path rebuilds it
    return build_checkpoint_meta(pose_name=label, pose_kwargs=pose_kwargs, depth_kwargs=depth_kwargs,
                                 pose_target=f"{cls.__module__}.{cls.__qualname__}", **extra)


def _prefixed_state(prefix: str, net: nn.Module) -> dict[str, torch.Tensor]:
    return {f"{prefix}{k}": v.detach().cpu().contiguous() for k, v in net.state_dict().items()}


def save_model_checkpoint(
    path: str | Path, depth_net: DepthNet, pose_net: PoseNet, meta: Mapping[str, Any]
) -> Path:
    """Write ``{"state_dict": {depth_net.*, pose_net.*}, "fusionvo": meta}`` to ``path`` (atomically)."""
    meta = _plain(dict(meta), "meta")
    for key in ("pose_net", "depth_net", "image_size"):
        if key not in meta:
            raise ValueError(f"checkpoint meta lacks {key!r}; build it with build_checkpoint_meta")
    state = {**_prefixed_state("depth_net.", depth_net), **_prefixed_state("pose_net.", pose_net)}
    buffer = io.BytesIO()  # serialised first: a full disk is then an OSError of the write, not torch's RuntimeError
    torch.save({"state_dict": state, META_KEY: meta}, buffer)
    return atomic_write_bytes(path, buffer.getbuffer())


def load_state_strict(net: nn.Module, state: Mapping[str, torch.Tensor], where: str) -> None:
    """``net.load_state_dict(state)``; one clear error naming the first missing/unexpected/mis-shaped key."""
    own = net.state_dict()
    for key in own:
        if key not in state:
            raise ValueError(f"{where}: missing key {key!r} for {type(net).__name__}")
    for key, value in state.items():
        if key not in own:
            raise ValueError(f"{where}: unexpected key {key!r} for {type(net).__name__}")
        if tuple(value.shape) != tuple(own[key].shape):
            raise ValueError(
                f"{where}: key {key!r} has shape {tuple(value.shape)}, expected {tuple(own[key].shape)}"
            )
    net.load_state_dict(state, strict=True)


def import_allowed(target: str, allow_import: str | Sequence[str] | None) -> bool:
    """Whether the class at ``target`` may be imported: fusionvo's own, or a package the user named."""
    allowed = [allow_import] if isinstance(allow_import, str) else list(allow_import or ())
    packages = {"fusionvo", *(p.strip() for item in allowed for p in str(item).split(",") if p.strip())}
    return any(target == p or target.startswith(f"{p}.") for p in packages)


def pose_net_of_meta(pose_meta: Mapping[str, Any], where: str, allow_import: str | Sequence[str] | None = None) -> PoseNet:
    """The pose net a checkpoint's ``pose_net`` meta describes: a registry name, or a plug-in's import
    path (``_target_``), which is imported only with the user's consent (``allow_import``)."""
    import importlib

    kwargs = dict(pose_meta)
    name, target = kwargs.pop("name", None), kwargs.pop("_target_", None)
    if target is None:
        if name is None:
            raise CheckpointError(f"{where}: checkpoint['{META_KEY}']['pose_net'] lacks 'name'")
        return build_pose_net(name, **kwargs)
    if not import_allowed(str(target), allow_import):
        package = str(target).split(".", 1)[0]
        raise CheckpointError(f"{where} holds the pose net {target} from outside fusionvo; importing it runs "
                              f"that code: pass allow_import={package} to allow it")
    module_name, _, attribute = str(target).rpartition(".")
    try:
        cls = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError, ValueError) as err:
        raise CheckpointError(f"{where}: its pose net {target} cannot be imported ({type(err).__name__}: {err})") from None
    if not (isinstance(cls, type) and issubclass(cls, PoseNet)):
        raise CheckpointError(f"{where}: its pose net {target} is not a fusionvo.models.PoseNet subclass")
    return cls(**kwargs)


def load_model_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu", allow_import: str | Sequence[str] | None = None
) -> tuple[DepthNet, PoseNet, dict[str, Any]]:
    """Rebuild ``(depth_net, pose_net, meta)`` from a fusionvo or Lightning checkpoint; nets in eval mode.

    ``allow_import``: packages whose pose-net classes a checkpoint may name (``"my_package"``), since
    rebuilding a plug-in imports the code the file names; fusionvo's own need none.
    """
    path = Path(path)
    checkpoint = read_checkpoint(path, map_location=map_location)
    meta = checkpoint[META_KEY]
    for key in ("pose_net", "depth_net"):
        if not isinstance(meta.get(key), dict):
            raise ValueError(f"{path}: checkpoint['{META_KEY}'] lacks a {key!r} dict")
    pose_net = pose_net_of_meta(meta["pose_net"], str(path), allow_import)
    depth_net = DepthNet(**meta["depth_net"])
    # a full training checkpoint keeps the live weights in state_dict and the evaluated average apart
    state = {**checkpoint["state_dict"], **(checkpoint.get(EMA_KEY) or {}).get("average", {})}
    for prefix, net in zip(NET_PREFIXES, (depth_net, pose_net)):
        own = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        load_state_strict(net, own, f"{path} ({prefix[:-1]})")
    return depth_net.eval(), pose_net.eval(), dict(meta)


def _evaluated_weights(path: str | Path, key: str) -> tuple[dict[str, Any], dict[str, torch.Tensor], str]:
    """``(checkpoint, weights, where)`` of the file a start key (``model.depth_init`` …) names: the EMA
    average of a full training checkpoint when it has one, else its ``state_dict``; ``where`` is the
    ``key=path`` every error about it names."""
    where = f"{key}={str(path)!r}"
    checkpoint = read_checkpoint(path, expect="state_dict", label=where)
    return checkpoint, {**checkpoint["state_dict"], **(checkpoint.get(EMA_KEY) or {}).get("average", {})}, where


def _prefixed(state: Mapping[str, torch.Tensor], prefix: str, where: str, expected: str = "") -> dict[str, torch.Tensor]:
    own = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    if not own:
        raise ValueError(f"{where}: the checkpoint holds no '{prefix}*' weights{expected}")
    return own


def check_depth_range(checkpoint: Mapping[str, Any], depth_range: tuple[float, float] | None, where: str) -> None:
    """One error when a start was trained in another ``(min_depth, max_depth)`` than the run's: its sigmoid
    disparity would stand for other depths (and its translations for another scale). A checkpoint that
    records no range (a bare state dict) passes."""
    if depth_range is None:
        return
    recorded = {**(checkpoint.get("hyper_parameters") or {}), **(checkpoint.get(META_KEY) or {})}
    trained = (recorded.get("min_depth"), recorded.get("max_depth"))
    if None in trained:
        return
    if not all(math.isclose(float(a), float(b), rel_tol=1e-6) for a, b in zip(trained, depth_range)):
        raise ValueError(f"{where}: trained with min_depth={float(trained[0])}, max_depth={float(trained[1])}; this "
                         f"run has model.min_depth={depth_range[0]}, model.max_depth={depth_range[1]} (set them to "
                         f"the checkpoint's, or train a start with this run's)")


def check_depth_input(checkpoint: Mapping[str, Any], depth_net: nn.Module, where: str) -> None:
    """One error when a start's depth net normalised its input otherwise than ``depth_net`` does: its weights
    would see images of another range. A checkpoint that records none predates the option (``"fixed"``)."""
    trained = ((checkpoint.get(META_KEY) or {}).get("depth_net") or {}).get("normalize_input", "fixed")
    own = getattr(depth_net, "normalize_input", "fixed")
    if trained != own:
        raise ValueError(f"{where}: its depth net was trained with normalize_input={trained!r}; this run has "
                         f"model.depth_net.normalize_input={own!r} (set it to the checkpoint's, or train a start "
                         "with this run's)")


def load_depth_init(depth_net: nn.Module, path: str | Path, depth_range: tuple[float, float] | None = None) -> Path:
    """Start ``depth_net`` from the depth weights of a fusionvo or Lightning checkpoint (``model.depth_init``).

    The evaluated weights are taken: the EMA average of a full training checkpoint when it has one,
    else its ``state_dict``. Every ``depth_net.*`` key must match ``depth_net`` (one error naming the
    first missing, unexpected or mis-shaped key); the pose net's keys are ignored. With ``depth_range``
    (the run's ``(min_depth, max_depth)``), a checkpoint trained in another range is one error too, and
    so is one whose depth net normalised its input otherwise (:func:`check_depth_input`).
    """
    checkpoint, state, where = _evaluated_weights(path, "model.depth_init")
    check_depth_range(checkpoint, depth_range, where)
    check_depth_input(checkpoint, depth_net, where)
    load_state_strict(depth_net, _prefixed(state, NET_PREFIXES[0], where), where)
    return Path(path)


def load_pose_init(pose_net: PoseNet, path: str | Path, depth_range: tuple[float, float] | None = None) -> list[str]:
    """Start ``pose_net``'s trunks (and regressors of the same shape) from the RGB pose net of a fusionvo or
    Lightning checkpoint (``model.pose_init``; e.g. the study's depth start); return the started modules.

    The evaluated weights are taken, as for :func:`load_depth_init`. The checkpoint's pose net must be an
    ``rgb`` one (``pose_net.encoder.*`` and ``pose_net.regressor.*``); any other is one error naming it.
    How each variant's trunks start: :func:`fusionvo.models.start_from_rgb_pose`. ``depth_range``: as for
    :func:`load_depth_init` (the start's translations are in its depth net's units).
    """
    checkpoint, state, where = _evaluated_weights(path, "model.pose_init")
    check_depth_range(checkpoint, depth_range, where)
    name = ((checkpoint.get(META_KEY) or {}).get("pose_net") or {}).get("name")
    if name is not None and name != "rgb":
        raise ValueError(f"{where}: its pose net is {name!r}; a pose start must be an 'rgb' pose net")
    encoder, regressor = (_prefixed(state, f"{NET_PREFIXES[1]}{part}.", where, " (an 'rgb' pose net expected)")
                          for part in ("encoder", "regressor"))
    return start_from_rgb_pose(pose_net, encoder, regressor, where)
