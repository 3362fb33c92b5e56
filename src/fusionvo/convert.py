"""Convert the MLF-VO authors' released weights into a fusionvo checkpoint.

    python -m fusionvo.convert from=mlfvo src=DIR out=model.ckpt variant=multi_layer|early|late|middle
                               [output_scale=0.001]

``DIR`` holds the release's ``encoder.pth`` (Monodepth2 encoder, plus int entries ``height``/``width``),
``depth.pth`` (Monodepth2 decoder) and ``pose.pth`` (the pose net of ``variant``). Every key of the three
files is consumed (``encoder.fc.*``, Monodepth2's unused ImageNet classifier, is dropped) and every
parameter and buffer of ours is filled, or a ``ValueError`` names the first missing/unexpected key.

The converted pose net reproduces the release's conventions: Euler x-y-z rotation, output scale 0.001
(0.01 for ``middle``, as its released code scales), disparity repeated to 3 channels, RGB fed
unnormalised, and ``temporal_order=True``: the release's net sees ``[I_prev, I_cur]`` and predicts
``T_prev→cur`` (its demo inverts that into the camera motion), which is our ``T_target→source`` for
``target = t, source = t+1``; see docs/architecture.md.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from rich.console import Console

from fusionvo.checkpoint import (
    build_checkpoint_meta,
    load_state_strict,
    read_checkpoint,
    save_model_checkpoint,
)
from fusionvo.models import DepthNet, PoseNet, build_pose_net

#: Release variant → (our pose net, output scale of the released code).
MLFVO_VARIANTS: dict[str, tuple[str, float]] = {
    "multi_layer": ("mlf", 0.001),
    "early": ("early", 0.001),
    "late": ("late", 0.001),
    "middle": ("middle", 0.01),
}
RELEASE_FILES = ("encoder.pth", "depth.pth", "pose.pth")

#: A conversion plan: our key → the source keys whose tensors (concatenated on dim 0) fill it.
Plan = dict[str, list[str]]

_CONV = re.compile(r"^(conv1|layer\d\.\d\.conv\d|layer\d\.0\.downsample\.0)\.weight$")
_BN = re.compile(
    r"^(bn1|layer\d\.\d\.bn\d|layer\d\.0\.downsample\.1)\.(?:(\d+)\.)?"
    r"(weight|bias|running_mean|running_var|num_batches_tracked)$"
)


def _release_conv_kind(module: str) -> str:
    """The authors' per-stream conv attribute (``conv7x7_k`` etc.) for a trunk conv's name."""
    if module == "conv1":
        return "conv7x7"
    return "conv1x1" if module.endswith("downsample.0") else "conv3x3"


def trunk_source_key(key: str, layout: str, stream: int = 0) -> str:
    """Source key for one of our trunk keys (without the trunk's own prefix).

    ``layout``: ``"plain"`` (torchvision names), ``"shared"`` (multi-layer: ``conv.module.weight``,
    ``bn.bn_k.*``) or ``"parallel"`` (late/middle: ``conv.conv3x3_k.weight``, ``bn.bn_k.*``; ``stream``
    picks ``k`` for our single-stream trunks).
    """
    conv, bn = _CONV.match(key), _BN.match(key)
    if layout == "plain" or (conv is None and bn is None):
        return key
    if conv is not None:
        module = conv.group(1)
        if layout == "shared":
            return f"{module}.module.weight"
        return f"{module}.{_release_conv_kind(module)}_{stream}.weight"
    module, own_stream, entry = bn.groups()
    k = int(own_stream) if own_stream is not None else stream
    return f"{module}.bn_{k}.{entry}"


def _head(ours: str, source: str, suffix: str = "") -> Plan:
    """Plan for a :class:`PoseRegressor` whose fc layers are named ``source.format(fc=...)``."""
    plan: Plan = {}
    for entry in ("weight", "bias"):
        plan[f"{ours}.fc1.{entry}"] = [f"{source.format(fc='fc1')}{suffix}.{entry}"]
        plan[f"{ours}.fc2.{entry}"] = [f"{source.format(fc='fc2')}{suffix}.{entry}"]
        # our final FC predicts [t, r]: the release's fc3_t and fc3_r stacked
        plan[f"{ours}.fc3.{entry}"] = [
            f"{source.format(fc='fc3_t')}{suffix}.{entry}",
            f"{source.format(fc='fc3_r')}{suffix}.{entry}",
        ]
    return plan


def mlfvo_pose_plan(variant: str, net: PoseNet) -> Plan:
    """Our pose-net key → release ``pose.pth`` keys, for every entry of ``net.state_dict()``."""
    own = list(net.state_dict())
    plan: Plan = {}

    def trunk(prefix: str, layout: str, stream: int = 0) -> None:
        for key in own:
            if key.startswith(prefix + "."):
                plan[key] = [trunk_source_key(key[len(prefix) + 1 :], layout, stream)]

    if variant == "multi_layer":
        trunk("encoder", "shared")
        for entry in ("weight", "bias"):
            plan[f"regressor.fc1.{entry}"] = [f"fc1.module.{entry}"]
            plan[f"regressor.fc2.{entry}"] = [f"fc2.module.{entry}"]
            plan[f"regressor.fc3.{entry}"] = [f"fc3_t.module.{entry}", f"fc3_r.module.{entry}"]
        plan["alpha"] = ["alpha"]
    elif variant == "early":
        trunk("encoder", "plain")
        plan.update(_head("regressor", "{fc}"))
    elif variant == "late":
        trunk("rgb_encoder", "parallel", 0)
        trunk("depth_encoder", "parallel", 1)
        plan.update(_head("rgb_regressor", "{fc}", ".linear_0"))
        plan.update(_head("depth_regressor", "{fc}", ".linear_1"))
        plan["alpha"] = ["alpha"]
    elif variant == "middle":
        trunk("rgb_encoder", "parallel", 0)
        trunk("depth_encoder", "parallel", 1)
        for entry in ("weight", "bias"):
            plan[f"rgb_embed.{entry}"] = [f"fc1.linear_0.{entry}"]
            plan[f"depth_embed.{entry}"] = [f"fc1.linear_1.{entry}"]
            plan[f"soft_fusion.{entry}"] = [f"soft_fusion.{entry}"]
            plan[f"regressor.fc1.{entry}"] = [f"fc2_1.{entry}"]
            plan[f"regressor.fc2.{entry}"] = [f"fc2_2.{entry}"]
            plan[f"regressor.fc3.{entry}"] = [f"fc3_t.{entry}", f"fc3_r.{entry}"]
    else:
        raise ValueError(f"unknown MLF-VO variant {variant!r}; valid: {', '.join(MLFVO_VARIANTS)}")
    unplanned = [key for key in own if key not in plan]
    if unplanned:  # a model change the plan does not know about
        raise RuntimeError(f"no conversion rule for {type(net).__name__} key {unplanned[0]!r}")
    return plan


def monodepth2_depth_plan(net: DepthNet) -> Plan:
    """Our depth-net key → Monodepth2 keys (``encoder.*`` of encoder.pth, ``decoder.N.*`` of depth.pth)."""
    plan: Plan = {}
    for key in net.state_dict():
        if key.startswith("encoder."):
            plan[key] = [key]
            continue
        match = re.match(r"^decoder\.stages\.(\d)\.(reduce|fuse)\.conv\.(weight|bias)$", key)
        if match:
            stage, part, entry = match.groups()
            index = 2 * int(stage) + (part == "fuse")
            plan[key] = [f"decoder.{index}.conv.conv.{entry}"]
            continue
        match = re.match(r"^decoder\.heads\.(\d)\.(weight|bias)$", key)
        if match is None:
            raise RuntimeError(f"no conversion rule for DepthNet key {key!r}")
        scale, entry = match.groups()
        plan[key] = [f"decoder.{10 + int(scale)}.conv.{entry}"]
    return plan


def apply_plan(
    plan: Plan,
    source: Mapping[str, Any],
    where: str,
    ignored: Sequence[str] = (),
    cat: Callable[[list[torch.Tensor]], torch.Tensor] = lambda parts: torch.cat(parts, dim=0),
) -> dict[str, torch.Tensor]:
    """Fill our keys from ``source``; every source key must be used (or listed in ``ignored``).

    Missing keys are reported before unexpected ones: a file of another variant then names the first
    key this variant needs.
    """
    for ours, keys in plan.items():
        for key in keys:
            if key not in source:
                raise ValueError(
                    f"{where}: missing key {key!r} (needed for our {ours!r}; "
                    "is it the file of another variant?)"
                )
            if not isinstance(source[key], torch.Tensor):
                raise ValueError(f"{where}: key {key!r} is a {type(source[key]).__name__}, expected a tensor")
    used = {key for keys in plan.values() for key in keys}
    for key in source:
        if key not in used and key not in ignored:
            raise ValueError(f"{where}: unexpected key {key!r} (not part of the expected release layout)")
    state = {}
    for ours, keys in plan.items():
        parts = [source[key] for key in keys]
        state[ours] = parts[0] if len(parts) == 1 else cat(parts)
    return state


def _load_release_file(directory: Path, name: str) -> dict[str, Any]:
    path = directory / name
    if not path.is_file():
        raise FileNotFoundError(
            f"MLF-VO release file not found: {path} (expected {', '.join(RELEASE_FILES)})"
        )
    return dict(read_checkpoint(path, expect="mapping"))


# Non-tensor entries Monodepth2's trainer saves in encoder.pth (trainer.save_model: height, width, use_stereo).
ENCODER_EXTRAS: dict[str, type] = {"height": int, "width": int, "use_stereo": bool}


def _check_encoder_extras(encoder: Mapping[str, Any], where: str) -> None:
    for key, kind in ENCODER_EXTRAS.items():
        value = encoder.get(key)
        if value is not None and (type(value) is not kind):  # bool is an int subclass: compare exactly
            raise ValueError(f"{where}: entry {key!r} is a {type(value).__name__}, expected {kind.__name__}")


def _image_size(encoder: Mapping[str, Any], where: str) -> tuple[int, int]:
    for key in ("height", "width"):
        if key not in encoder:
            raise ValueError(f"{where}: missing int entry {key!r} (the training resolution)")
    height, width = (int(encoder[k]) for k in ("height", "width"))
    if height % 32 or width % 32:
        raise ValueError(f"{where}: height/width {height}x{width} are not multiples of 32")
    return height, width


def mlfvo_pose_kwargs(
    variant: str, height: int, width: int, output_scale: float | None = None
) -> dict[str, Any]:
    """Our pose-net kwargs that reproduce the release's ``variant``."""
    if variant not in MLFVO_VARIANTS:
        raise ValueError(f"unknown MLF-VO variant {variant!r}; valid: {', '.join(MLFVO_VARIANTS)}")
    kwargs: dict[str, Any] = {
        "height": height,
        "width": width,
        "rotation": "euler",
        "output_scale": MLFVO_VARIANTS[variant][1] if output_scale is None else float(output_scale),
        "depth_channels": 3,
        "normalize_rgb": False,
        "temporal_order": True,
    }
    if variant == "multi_layer":
        kwargs.update(threshold=0.02, exchange="release")
    return kwargs


def convert_mlfvo(
    src: str | Path, variant: str, output_scale: float | None = None
) -> tuple[DepthNet, PoseNet, dict[str, Any]]:
    """Build our ``(depth_net, pose_net, meta)`` from the release directory ``src``."""
    if variant not in MLFVO_VARIANTS:
        raise ValueError(f"unknown MLF-VO variant {variant!r}; valid: {', '.join(MLFVO_VARIANTS)}")
    src = Path(src)
    encoder, decoder, pose = (_load_release_file(src, name) for name in RELEASE_FILES)
    _check_encoder_extras(encoder, str(src / "encoder.pth"))
    height, width = _image_size(encoder, str(src / "encoder.pth"))
    depth_net = DepthNet()
    plan = monodepth2_depth_plan(depth_net)
    encoder_plan = {k: v for k, v in plan.items() if k.startswith("encoder.")}
    decoder_plan = {k: v for k, v in plan.items() if not k.startswith("encoder.")}
    depth_state = apply_plan(
        encoder_plan,
        encoder,
        str(src / "encoder.pth"),
        ignored=(*ENCODER_EXTRAS, "encoder.fc.weight", "encoder.fc.bias"),
    )
    depth_state.update(apply_plan(decoder_plan, decoder, str(src / "depth.pth")))
    load_state_strict(depth_net, depth_state, str(src / "encoder.pth + depth.pth"))

    name = MLFVO_VARIANTS[variant][0]
    kwargs = mlfvo_pose_kwargs(variant, height, width, output_scale)
    pose_net = build_pose_net(name, **kwargs)
    pose_state = apply_plan(mlfvo_pose_plan(variant, pose_net), pose, str(src / "pose.pth"))
    load_state_strict(pose_net, pose_state, str(src / "pose.pth"))
    meta = build_checkpoint_meta(
        name, kwargs, {}, image_size=(height, width), source={"format": "mlfvo", "variant": variant}
    )
    return depth_net.eval(), pose_net.eval(), meta


def main(argv: Sequence[str] | None = None) -> Path:
    """CLI: ``from=mlfvo src=DIR out=FILE variant=V [output_scale=S] [debug=true]``, in this process (``argv``:
    the arguments, None: ``sys.argv[1:]``); a failure ends in ``SystemExit`` with the code of
    :mod:`fusionvo.utils.cli` (bad input: one ``error:`` line, exit code 2)."""
    from fusionvo.utils.cli import run_main

    return run_main(convert, argv, prog="fusionvo.convert")


def parse_args(argv: Sequence[str]) -> dict[str, Any]:
    """The CLI's ``key=value`` arguments, checked: ``{from, src, out, variant[, output_scale]}``."""
    args = list(argv)
    for arg in args:
        if "=" not in arg:
            raise ValueError(f"arguments are key=value overrides, got {arg!r}")
    cfg = OmegaConf.to_container(OmegaConf.from_dotlist(args))
    cfg.pop("debug", None)  # the error policy's (fusionvo.utils.cli.run_main)
    allowed = {"from", "src", "out", "variant", "output_scale", "debug"}
    for key in cfg:
        if key not in allowed:
            raise ValueError(f"unknown option {key!r}; valid: {', '.join(sorted(allowed))}")
    for key in ("from", "src", "out", "variant"):
        if cfg.get(key) in (None, ""):
            raise ValueError(
                f"missing {key}=...; usage: from=mlfvo src=DIR out=model.ckpt variant=multi_layer"
            )
    if cfg["from"] != "mlfvo":
        raise ValueError(f"unknown source format from={cfg['from']!r}; valid: mlfvo")
    return cfg


def convert(argv: Sequence[str] | None = None) -> Path:
    """The CLI's work: parse ``key=value`` arguments, convert, write the checkpoint."""
    cfg = parse_args(sys.argv[1:] if argv is None else argv)
    console = Console()
    console.print(f"converting MLF-VO release [bold]{cfg['src']}[/] (variant {cfg['variant']})")
    depth_net, pose_net, meta = convert_mlfvo(cfg["src"], str(cfg["variant"]), cfg.get("output_scale"))
    out = save_model_checkpoint(cfg["out"], depth_net, pose_net, meta)
    count = sum(p.numel() for p in pose_net.parameters())
    console.print(
        f"wrote [bold]{out}[/]: pose net {meta['pose_net']['name']} ({count:,} parameters), "
        f"image size {meta['image_size'][0]}x{meta['image_size'][1]}"
    )
    return out


if __name__ == "__main__":
    main()
