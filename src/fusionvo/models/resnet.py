"""The one ResNet-18 trunk of fusionvo: S input streams, shared convolutions, per-stream batch norm,
optional channel exchange.

Streams travel stacked on the batch dimension: a trunk with ``S`` streams takes ``(S·B, C, H, W)`` (or a
list of ``S`` tensors ``(B, C, H, W)``), runs every convolution ONCE on the whole stack (the weights are
shared), and normalises each ``B``-chunk with that stream's own :class:`~torch.nn.BatchNorm2d`.
With ``S = 1`` it is a plain ResNet-18 without the classifier, parameter for parameter.

Parameter names follow torchvision's ``resnet18`` (``conv1``, ``bn1``, ``layer1.0.conv1``, …,
``layer2.0.downsample.0/1``); a per-stream batch norm adds the stream index (``bn1.0.weight``,
``bn1.1.weight``), so an ImageNet checkpoint given by local path loads with :func:`load_torchvision_resnet18`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

#: Channels of the five feature maps a trunk returns (strides 2, 4, 8, 16, 32).
FEATURE_CHANNELS: tuple[int, ...] = (64, 64, 128, 256, 512)
_EXCHANGE_MODES = ("paper", "release", "all")


class StreamBatchNorm2d(nn.ModuleList):
    """One :class:`~torch.nn.BatchNorm2d` per stream (state-dict keys ``<name>.<stream>.<entry>``).

    Input ``(S·B, C, H, W)`` with the streams stacked on the batch dimension; output the same shape,
    chunk ``k`` normalised by stream ``k``'s statistics and affine parameters.
    """

    def __init__(self, channels: int, num_streams: int) -> None:
        super().__init__(nn.BatchNorm2d(channels) for _ in range(num_streams))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training or torch.is_grad_enabled():
            chunks = x.chunk(len(self), dim=0)
            return torch.cat([bn(chunk) for bn, chunk in zip(self, chunks)], dim=0)
        return self._inference(x)

    def _inference(self, x: torch.Tensor) -> torch.Tensor:
        # Eval without autograd: every stream's BN is an affine map; apply all of them in ONE pass over
        # a (S, B, C, H, W) view instead of S batch-norm calls and a concatenation.
        weight, bias, mean, var = (
            torch.stack([getattr(bn, name).float() for bn in self])
            for name in ("weight", "bias", "running_mean", "running_var")
        )
        scale = weight * torch.rsqrt(var + self[0].eps)
        shift = bias - mean * scale
        s, c = scale.shape
        view = x.view(s, x.shape[0] // s, c, *x.shape[2:])
        out = torch.addcmul(
            shift.to(x.dtype).view(s, 1, c, 1, 1), view, scale.to(x.dtype).view(s, 1, c, 1, 1)
        )
        return out.reshape(x.shape)

    def scales(self) -> torch.Tensor:
        """The stacked per-stream γ, shape ``(S, C)``."""
        return torch.stack([bn.weight for bn in self])


@dataclass(frozen=True)
class ExchangeSpec:
    """Where and how channel exchange acts (two streams only).

    ``mode``:
      * ``"paper"``: stream 0 (RGB) may exchange its first half of channels, stream 1 (depth) its
        second half; only those channels are regularised and only those are swapped.
      * ``"release"``: the authors' released code: regulariser on the paper's halves, but every channel
        of either stream whose ``|γ|`` falls below the threshold is swapped.
      * ``"all"``: every channel of both streams is exchangeable (and regularised).
    """

    threshold: float = 0.02
    mode: str = "paper"

    def __post_init__(self) -> None:
        if self.mode not in _EXCHANGE_MODES:
            raise ValueError(f"channel exchange mode must be one of {_EXCHANGE_MODES}, got {self.mode!r}")
        if not self.threshold >= 0:
            raise ValueError(f"channel exchange threshold must be >= 0, got {self.threshold!r}")

    def exchangeable(self, channels: int) -> tuple[slice, slice]:
        """Channel ranges of stream 0 and stream 1 that the regulariser acts on."""
        if self.mode == "all":
            return slice(0, channels), slice(0, channels)
        half = channels // 2
        return slice(0, half), slice(half, channels)


STREAM_LABELS = ("rgb", "depth")  # stream 0, stream 1 of a two-stream trunk


@dataclass(frozen=True)
class ExchangeCount:
    """Channels of one stream of one BN layer with channel exchange: exchanged / exchangeable / all."""

    layer: str
    stream: str
    exchanged: int
    exchangeable: int
    channels: int

    @property
    def fraction(self) -> float:
        """Exchanged share of the exchangeable channels."""
        return self.exchanged / self.exchangeable if self.exchangeable else 0.0


def exchange_summary(counts: Sequence[ExchangeCount]) -> dict | None:
    """What a run records of channel exchange (``metrics.json`` ``"exchange"``); None without CE.

    ``mean_exchangeable``: the mean over layers and streams of the exchanged share of the exchangeable
    channels; ``mean_of_all``: the same over all channels (half of it in the paper's mode).
    """
    if not counts:
        return None
    return {
        "mean_exchangeable": sum(c.fraction for c in counts) / len(counts),
        "mean_of_all": sum(c.exchanged / c.channels for c in counts) / len(counts),
        "exchanged": sum(c.exchanged for c in counts),
        "exchangeable": sum(c.exchangeable for c in counts),
        "layers": {f"{c.layer}/{c.stream}": {"exchanged": c.exchanged, "exchangeable": c.exchangeable,
                                             "channels": c.channels, "fraction": c.fraction} for c in counts},
    }


class ChannelExchange(nn.Module):
    """Channel Exchange (Wang et al. 2020) between two streams after a :class:`StreamBatchNorm2d`.

    A channel of stream ``k`` whose ``|γ_k|`` is below ``threshold`` (and which the spec lets stream ``k``
    swap) is replaced by the same channel of the other stream's batch-norm output.
    """

    def __init__(self, bn: StreamBatchNorm2d, spec: ExchangeSpec) -> None:
        super().__init__()
        if len(bn) != 2:
            raise ValueError(f"channel exchange needs exactly 2 streams, got {len(bn)}")
        channels = bn[0].num_features
        self.spec = spec
        self.exchangeable = spec.exchangeable(channels)
        # Which channels each stream may swap; not persistent: it follows from the spec.
        allowed = torch.zeros(2, channels, dtype=torch.bool)
        for stream, span in enumerate(self.exchangeable):
            allowed[stream, span] = True
        if spec.mode == "release":
            allowed[:] = True
        self.register_buffer("allowed", allowed, persistent=False)

    def exchange_mask(self, scales: torch.Tensor) -> torch.Tensor:
        """Boolean ``(2, C)``: ``True`` where stream ``k`` takes channel ``c`` from the other stream.

        Decided in fp32 whatever the dtype of ``scales``: in bf16 both ``|γ|`` and the threshold would
        round (0.02 → 0.020020), so channels just below the threshold would stay unexchanged.
        """
        return (scales.detach().float().abs() < float(self.spec.threshold)) & self.allowed

    def forward(self, x: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
        """``x``: ``(2·B, C, H, W)`` batch-norm outputs (stream 0 first); ``scales``: ``(2, C)`` γ."""
        mask = self.exchange_mask(scales)
        if not bool(mask.any()):  # the common case early in training: nothing to swap
            return x
        batch = x.shape[0] // 2
        swapped = torch.cat([x[batch:], x[:batch]], dim=0)
        per_sample = mask.repeat_interleave(batch, dim=0)[:, :, None, None]
        return torch.where(per_sample, swapped, x)


def _make_bn(channels: int, num_streams: int, private_bn: bool) -> nn.Module:
    if num_streams > 1 and private_bn:
        return StreamBatchNorm2d(channels, num_streams)
    return nn.BatchNorm2d(channels)


class BasicBlock(nn.Module):
    """ResNet basic block over stacked streams; channel exchange (if any) after ``bn2``.

    ``(S·B, C_in, H, W) -> (S·B, C_out, H/stride, W/stride)``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        stride: int,
        num_streams: int,
        private_bn: bool,
        exchange: ExchangeSpec | None,
    ) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn1 = _make_bn(out_channels, num_streams, private_bn)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.bn2 = _make_bn(out_channels, num_streams, private_bn)
        self.exchange = ChannelExchange(self.bn2, exchange) if exchange is not None else None
        self.downsample: nn.Sequential | None = None
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                _make_bn(out_channels, num_streams, private_bn),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        if self.exchange is not None:
            out = self.exchange(out, self.bn2.scales())
        identity = x if self.downsample is None else self.downsample(x)
        return F.relu(out + identity, inplace=True)


class ResNetTrunk(nn.Module):
    """ResNet-18 encoder (no classifier) over ``S`` weight-sharing streams.

    Args:
        frame_channels: channels of each image stacked in one stream's input, e.g. ``(3, 3)`` for an RGB
            pair, ``(3, 3, 1, 1)`` for an RGB-D pair; the first conv takes ``sum(frame_channels)``
            channels (every stream the same, since the conv is shared). Only used for the layout of
            the ImageNet weights in :func:`load_torchvision_resnet18`.
        num_streams: ``S``; every convolution is shared by the streams.
        private_bn: one batch norm per stream (``S > 1``), else one shared batch norm.
        exchange: channel exchange after the second batch norm of every residual block (``S = 2`` only).
        pretrained: local path of a torchvision ``resnet18`` state dict, or ``None``.

    ``forward(x)`` with ``x``: ``(S·B, C, H, W)`` or a list of ``S`` tensors ``(B, C, H, W)`` returns the
    five feature maps ``[(S·B, 64, H/2, W/2), (S·B, 64, H/4, W/4), (S·B, 128, H/8, W/8),
    (S·B, 256, H/16, W/16), (S·B, 512, H/32, W/32)]``.
    """

    def __init__(
        self,
        frame_channels: Sequence[int] = (3,),
        num_streams: int = 1,
        private_bn: bool = True,
        exchange: ExchangeSpec | None = None,
        pretrained: str | Path | None = None,
    ) -> None:
        super().__init__()
        if num_streams < 1:
            raise ValueError(f"num_streams must be >= 1, got {num_streams}")
        if exchange is not None and (num_streams != 2 or not private_bn):
            raise ValueError("channel exchange needs num_streams=2 with private batch norms")
        if not frame_channels or any(c < 1 for c in frame_channels):
            raise ValueError(f"frame_channels must be positive channel counts, got {tuple(frame_channels)}")
        self.frame_channels = tuple(int(c) for c in frame_channels)
        self.in_channels = sum(self.frame_channels)
        self.num_streams = num_streams
        self.conv1 = nn.Conv2d(self.in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = _make_bn(64, num_streams, private_bn)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        widths = FEATURE_CHANNELS[1:]
        in_width = 64
        for index, width in enumerate(widths, start=1):
            stride = 1 if index == 1 else 2
            layer = nn.Sequential(
                BasicBlock(in_width, width, stride, num_streams, private_bn, exchange),
                BasicBlock(width, width, 1, num_streams, private_bn, exchange),
            )
            self.add_module(f"layer{index}", layer)
            in_width = width
        self._init_weights()
        if pretrained is not None:
            load_torchvision_resnet18(self, pretrained)

    def _init_weights(self) -> None:
        # torchvision's ResNet initialisation.
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def _check(self, x: torch.Tensor, shape: str) -> None:
        if x.dim() != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"trunk input must have shape {shape}, got {tuple(x.shape)}")
        height, width = x.shape[-2:]
        if height % 32 or width % 32:
            raise ValueError(f"input height and width must be divisible by 32, got {height}x{width}")

    def stack_streams(self, x: torch.Tensor | Sequence[torch.Tensor]) -> torch.Tensor:
        """Validate the input and stack the streams on the batch dimension: ``(S·B, C, H, W)``."""
        if not isinstance(x, torch.Tensor):
            if len(x) != self.num_streams:
                raise ValueError(f"trunk expects {self.num_streams} stream tensor(s), got {len(x)}")
            x = x[0] if len(x) == 1 else torch.cat(list(x), dim=0)
        self._check(x, f"(S*B, {self.in_channels}, H, W)")
        return x

    def forward(self, x: torch.Tensor | Sequence[torch.Tensor]) -> list[torch.Tensor]:
        x = self.stack_streams(x)
        features = [F.relu(self.bn1(self.conv1(x)), inplace=True)]
        out = self.maxpool(features[0])
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            out = layer(out)
            features.append(out)
        return features

    def encode(self, x: torch.Tensor | Sequence[torch.Tensor]) -> torch.Tensor:
        """Only the last feature map ``(S·B, 512, H/32, W/32)`` (what the pose nets use)."""
        return self.forward(x)[-1]

    def exchange_modules(self) -> list[tuple[str, ChannelExchange, StreamBatchNorm2d]]:
        """``(block name, exchange, its batch norm)`` for every block with channel exchange."""
        found = []
        for name, module in self.named_modules():
            if isinstance(module, BasicBlock) and module.exchange is not None:
                found.append((name, module.exchange, module.bn2))
        return found


def _stream_bn_prefixes(trunk: nn.Module) -> set[str]:
    return {name for name, module in trunk.named_modules() if isinstance(module, StreamBatchNorm2d)}


def torchvision_key(trunk: nn.Module, key: str) -> str:
    """The torchvision ``resnet18`` key a trunk state-dict key is initialised from.

    ``"layer1.0.bn1.1.weight"`` (stream 1's batch norm) → ``"layer1.0.bn1.weight"``; other keys are equal.
    """
    owner, _, entry = key.rpartition(".")
    prefix, _, stream = owner.rpartition(".")
    if stream.isdigit() and prefix in _stream_bn_prefixes(trunk):
        return f"{prefix}.{entry}"
    return key


def _adapt_first_conv(weight: torch.Tensor, frame_channels: Sequence[int], path: Path | str) -> torch.Tensor:
    """ImageNet ``(64, 3, 7, 7)`` first-conv weights for a stack of frames, Monodepth2-style.

    Each 3-channel frame gets the RGB filters, each 1-channel frame their sum over RGB (a grey image then
    responds like an RGB image of equal channels), and the result is divided by the number of frames so
    that activations keep their ImageNet scale.
    """
    parts = [_frame_filters(weight, channels, path) for channels in frame_channels]
    return torch.cat(parts, dim=1) / len(frame_channels)


def _frame_filters(rgb_filters: torch.Tensor, channels: int, where: Path | str) -> torch.Tensor:
    """RGB first-conv filters ``(64, 3, 7, 7)`` for one input frame: as they are for a 3-channel frame,
    summed over RGB ``(64, 1, 7, 7)`` for a 1-channel one (a grey image responds like its RGB equal)."""
    if channels == 3:
        return rgb_filters
    if channels == 1:
        return rgb_filters.sum(dim=1, keepdim=True)
    raise ValueError(f"{where}: cannot start a first conv for a {channels}-channel frame; frames must have "
                     "1 or 3 channels")


def _first_conv_from_frames(weight: torch.Tensor, frame_channels: Sequence[int], where: str) -> torch.Tensor:
    """A trained trunk's first-conv weights ``(64, 3·F, 7, 7)`` over ``F`` RGB frames, for another stack.

    The first ``F`` frames of ``frame_channels`` get the trained filters in order (a 1-channel frame their
    sum over RGB); any further frames get zero filters. So an RGB-pair start gives an RGB-D early-fusion
    trunk that computes, at first, what the start computes, and a disparity-pair trunk that reads each
    disparity as a grey image.
    """
    sources = weight.shape[1] // 3
    if len(frame_channels) < sources:
        raise ValueError(f"{where}: the start's first conv takes {sources} RGB frames, this trunk only "
                         f"{len(frame_channels)} ({tuple(frame_channels)})")
    parts = [_frame_filters(weight[:, 3 * index:3 * index + 3], channels, where) if index < sources
             else weight.new_zeros(weight.shape[0], channels, *weight.shape[2:])
             for index, channels in enumerate(frame_channels)]
    return torch.cat(parts, dim=1)


def load_trunk_state(trunk: ResNetTrunk, state: Mapping[str, torch.Tensor], where: str, imagenet: bool) -> None:
    """Initialise ``trunk`` from a single-stream trunk's state dict (torchvision ``resnet18`` names).

    Per-stream batch norms all receive the single batch norm; ``fc.*`` is ignored; a missing
    ``num_batches_tracked`` leaves the counter at 0. The first conv: ``imagenet`` weights ``(64, 3, 7, 7)``
    are replicated over the trunk's frames (:func:`_adapt_first_conv`); a trained trunk's ``(64, 3·F, 7, 7)``
    go to its first ``F`` frames (:func:`_first_conv_from_frames`). Any other unknown, missing or
    mis-shaped key raises ``ValueError`` naming the key and ``where``.
    """
    own = trunk.state_dict()
    wanted = {key: torchvision_key(trunk, key) for key in own}
    known = set(wanted.values()) | {"fc.weight", "fc.bias"}
    for key in state:
        if key not in known:
            raise ValueError(f"{where}: unexpected key {key!r} for a torchvision resnet18 state dict")
    loaded = {}
    for key, source in wanted.items():
        if source not in state:
            if source.endswith("num_batches_tracked"):
                loaded[key] = own[key]
                continue
            raise ValueError(f"{where}: missing key {source!r} (torchvision resnet18 layout expected)")
        value = state[source]
        if key == "conv1.weight":
            if imagenet and tuple(value.shape) != (64, 3, 7, 7):
                raise ValueError(
                    f"{where}: key 'conv1.weight' has shape {tuple(value.shape)}, expected (64, 3, 7, 7)"
                )
            if not imagenet and (value.dim() != 4 or value.shape[1] % 3):
                raise ValueError(f"{where}: key 'conv1.weight' has shape {tuple(value.shape)}, expected "
                                 "(64, 3·F, 7, 7) for F RGB frames")
            value = (_adapt_first_conv(value, trunk.frame_channels, where) if imagenet
                     else _first_conv_from_frames(value, trunk.frame_channels, where))
        if value.shape != own[key].shape:
            raise ValueError(
                f"{where}: key {source!r} has shape {tuple(value.shape)}, expected {tuple(own[key].shape)}"
            )
        loaded[key] = value
    trunk.load_state_dict(loaded, strict=True)


def load_torchvision_resnet18(trunk: ResNetTrunk, path: str | Path) -> None:
    """Initialise ``trunk`` from a torchvision ``resnet18`` state dict at a local ``path`` (no download).

    The ImageNet layout of :func:`load_trunk_state`: the first conv is replicated over the trunk's frames
    (:func:`_adapt_first_conv`); errors name the key and the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"pretrained ResNet-18 weights not found: {path} (expected a local .pth file)"
        )
    from fusionvo.checkpoint import read_checkpoint  # imports fusionvo.models: not at module level

    state = read_checkpoint(path, expect="mapping")
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    load_trunk_state(trunk, state, str(path), imagenet=True)
