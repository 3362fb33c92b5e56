"""Cross-attention fusion: the RGB stream's feature map attends to the depth stream's (a seventh strategy).

None of the six strategies lets one stream choose *where* to look in the other: early fusion stacks
channels pixel by pixel, late and middle fusion mix global vectors, channel exchange swaps whole
channels. Here every position of the RGB feature map (1/32 scale) queries all positions of the depth
feature map with multi-head attention, and the attended depth features are added to the RGB ones::

    f = f_rgb + W_out · softmax(Q(f_rgb) K(f_depth)ᵀ / √d) V(f_depth),   pose = regressor(f)

``W_out`` starts at zero, so at step 0 the net is an RGB pose net (its trunk and regressor can start from
the shared start's rgb pose net, ``model.pose_init``) and the depth path opens only as far as it helps.

Built only on the public plug-in contract (``docs/extending.md``): a :class:`~fusionvo.models.PoseNet`
subclass implementing :meth:`regress`, from :class:`~fusionvo.models.ResNetTrunk` and
:class:`~fusionvo.models.PoseRegressor`. Select it with ``fusion=attention``.

    >>> import torch
    >>> net = CrossAttentionPose(height=64, width=192)
    >>> net(torch.rand(2, 3, 64, 192), torch.rand(2, 3, 64, 192),
    ...     torch.rand(2, 1, 64, 192), torch.rand(2, 1, 64, 192)).shape
    torch.Size([2, 6])
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fusionvo.models import PoseNet, PoseRegressor, ResNetTrunk

FEATURES = 512  # channels of the trunk's last feature map


class CrossAttentionPose(PoseNet):
    """Two trunks; the RGB map attends to the depth map (``heads`` heads of ``dim // heads``), residual.

    Args:
        heads: attention heads.
        dim: width of the queries, keys and values (a multiple of ``heads``).
        **common: the :class:`~fusionvo.models.PoseNet` arguments (height, width, rotation, ...).
    """

    name = "attention"

    def __init__(self, heads: int = 4, dim: int = 128, **common) -> None:
        super().__init__(**common)
        if heads < 1 or dim < heads or dim % heads:
            raise ValueError(f"fusion.pose_net: dim={dim} must be a positive multiple of heads={heads}")
        c, pretrained = self.depth_channels, common.get("pretrained")
        self.heads = heads
        self.rgb_encoder = ResNetTrunk((3, 3), pretrained=pretrained)
        self.depth_encoder = ResNetTrunk((c, c), pretrained=pretrained)
        self.query = nn.Conv2d(FEATURES, dim, 1)
        self.key = nn.Conv2d(FEATURES, dim, 1)
        self.value = nn.Conv2d(FEATURES, dim, 1)
        self.out = nn.Conv2d(dim, FEATURES, 1)
        nn.init.zeros_(self.out.weight)  # the depth path starts closed: the net starts as an rgb net
        nn.init.zeros_(self.out.bias)
        self.regressor = PoseRegressor(self.feature_size)

    def attend(self, rgb_features: torch.Tensor, depth_features: torch.Tensor) -> torch.Tensor:
        """The attended depth features ``(B, 512, h, w)`` for each RGB position (before the residual)."""
        b, _, h, w = rgb_features.shape

        def tokens(x: torch.Tensor) -> torch.Tensor:  # (B, dim, h, w) -> (B, heads, h·w, dim/heads)
            return x.flatten(2).unflatten(1, (self.heads, -1)).transpose(2, 3)

        q = tokens(self.query(rgb_features))
        k, v = tokens(self.key(depth_features)), tokens(self.value(depth_features))
        attended = F.scaled_dot_product_attention(q, k, v)  # (B, heads, h·w, dim/heads)
        return self.out(attended.transpose(2, 3).flatten(1, 2).unflatten(2, (h, w)))

    def regress(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        rgb_features = self.rgb_encoder.encode(rgb)
        fused = rgb_features + self.attend(rgb_features, self.depth_encoder.encode(depth))
        return self.regressor(fused.flatten(1))
