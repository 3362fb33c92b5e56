"""Monodepth2 depth network: ResNet-18 encoder + U-Net decoder with sigmoid disparity at 4 scales."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from fusionvo.models.normalise import normalise_fixed, standardise
from fusionvo.models.recording import RecordsInitKwargs
from fusionvo.models.resnet import FEATURE_CHANNELS, ResNetTrunk

#: Decoder widths at strides 2, 4, 8, 16, 32 (Monodepth2's ``num_ch_dec``).
DECODER_CHANNELS: tuple[int, ...] = (16, 32, 64, 128, 256)
NUM_SCALES = 4
INPUT_NORMALISATIONS = ("fixed", "per_image")


@dataclass
class DepthOutput:
    """``disp[s]``: ``(B, 1, H/2^s, W/2^s)`` sigmoid disparity for scales ``s = 0..3``."""

    disp: list[torch.Tensor]


class ConvELU(nn.Module):
    """3×3 reflection-padded conv + ELU: ``(B, C_in, H, W) -> (B, C_out, H, W)``."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 3, padding=1, padding_mode="reflect")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.elu(self.conv(x), inplace=True)


class DecoderStage(nn.Module):
    """One decoder level: reduce, upsample ×2 (nearest), concatenate the skip feature, fuse."""

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int) -> None:
        super().__init__()
        self.reduce = ConvELU(in_channels, out_channels)
        self.fuse = ConvELU(out_channels + skip_channels, out_channels)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None) -> torch.Tensor:
        x = F.interpolate(self.reduce(x), scale_factor=2.0, mode="nearest")
        if skip is not None:
            x = torch.cat([x, skip], dim=1)
        return self.fuse(x)


class DepthDecoder(nn.Module):
    """U-Net decoder over the trunk's five features.

    ``stages[k]`` works at encoder level ``4 - k`` (``stages[0]``: stride 32 → 16, …,
    ``stages[4]``: 2 → 1);
    ``heads[s]`` is the disparity head of scale ``s`` (stride ``2^s``).
    """

    def __init__(self) -> None:
        super().__init__()
        stages = []
        in_channels = FEATURE_CHANNELS[-1]
        for level in range(4, -1, -1):
            skip = FEATURE_CHANNELS[level - 1] if level > 0 else 0
            stages.append(DecoderStage(in_channels, skip, DECODER_CHANNELS[level]))
            in_channels = DECODER_CHANNELS[level]
        self.stages = nn.ModuleList(stages)
        self.heads = nn.ModuleList(
            nn.Conv2d(DECODER_CHANNELS[s], 1, 3, padding=1, padding_mode="reflect") for s in range(NUM_SCALES)
        )

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        disp: list[torch.Tensor | None] = [None] * NUM_SCALES
        x = features[-1]
        for stage, level in zip(self.stages, range(4, -1, -1)):
            x = stage(x, features[level - 1] if level > 0 else None)
            if level < NUM_SCALES:
                disp[level] = torch.sigmoid(self.heads[level](x))
        return disp  # type: ignore[return-value]


class DepthNet(RecordsInitKwargs, nn.Module):
    """Monodepth2 depth network (14,329,236 parameters).

    ``forward(image)`` with ``image``: ``(B, 3, H, W)`` RGB in ``[0, 1]``, ``H`` and ``W`` divisible by 32,
    returns a :class:`DepthOutput`; the outputs are float32 whatever precision the net runs in.

    Args:
        pretrained: local path of a torchvision ``resnet18`` state dict for the encoder, or ``None``.
        normalize_input: ``"fixed"``: ``(x − 0.45) / 0.225`` (Monodepth2); ``"per_image"``: each image
            standardised by its own mean and std, so an image at a few per cent of the light gives the
            net the same input (:func:`fusionvo.models.normalise.standardise`).
    """

    def __init__(self, pretrained: str | Path | None = None, normalize_input: str = "fixed") -> None:
        super().__init__()
        if normalize_input not in INPUT_NORMALISATIONS:
            raise ValueError(f"depth net normalize_input must be one of {INPUT_NORMALISATIONS}, got {normalize_input!r}")
        self.normalize_input = normalize_input
        self.encoder = ResNetTrunk(frame_channels=(3,), pretrained=pretrained)
        self.decoder = DepthDecoder()

    def forward(self, image: torch.Tensor) -> DepthOutput:
        if image.dim() != 4 or image.shape[1] != 3:
            raise ValueError(f"depth net input must have shape (B, 3, H, W), got {tuple(image.shape)}")
        weight = self.encoder.conv1.weight
        x = standardise(image)[0] if self.normalize_input == "per_image" else normalise_fixed(image)
        x = x.to(weight.dtype)
        if weight.is_contiguous(memory_format=torch.channels_last):
            x = x.contiguous(memory_format=torch.channels_last)
        disp = self.decoder(self.encoder(x))
        return DepthOutput(disp=[d.float() for d in disp])
