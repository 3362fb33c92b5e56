"""Warping geometry: pose vectors ↔ SE(3), back-projection, projection and view synthesis.

Conventions (see docs/architecture.md):

* Pose vector ``(B, 6)`` = ``[tx, ty, tz, rx, ry, rz]``; rotation as axis-angle or Euler x-y-z with
  ``R = Rx · Ry · Rz`` (the SfMLearner / MLF-VO release convention; kornia's Euler helpers use
  ``Rz · Ry · Rx``, so that one is written here by hand).
* ``T`` maps target-camera points to source-camera points: ``X_s = T · X_t``.
* Pixel coordinates: the centre of pixel (row v, column u) is at integer ``(u, v)``; the image spans
  ``[-0.5, W - 0.5] × [-0.5, H - 0.5]``. With ``align_corners=False`` this normalises to
  ``x = (2u + 1) / W - 1`` and ``y = (2v + 1) / H - 1``, so ``[-1, 1]`` is exactly the image extent.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import kornia.geometry.conversions as kconv
import torch
import torch.nn.functional as F

Rotation = Literal["axisangle", "euler"]
_ROTATIONS = ("axisangle", "euler")
# Points closer than this to the camera plane are treated as behind the camera.
_MIN_Z = 1e-3


def _check_rotation(rotation: str) -> None:
    if rotation not in _ROTATIONS:
        raise ValueError(f"rotation must be one of {_ROTATIONS}, got {rotation!r}")


def _check_shape(name: str, tensor: torch.Tensor, expected: str, ok: bool) -> None:
    if not ok:
        raise ValueError(f"{name} must have shape {expected}, got {tuple(tensor.shape)}")


def euler_to_rotation_matrix(angles: torch.Tensor) -> torch.Tensor:
    """Euler angles ``(B, 3)`` = ``[rx, ry, rz]`` (radians) to ``R = Rx · Ry · Rz`` of shape ``(B, 3, 3)``."""
    cx, cy, cz = angles.cos().unbind(-1)
    sx, sy, sz = angles.sin().unbind(-1)
    # Rx·Ry·Rz multiplied out by hand: one stack instead of three small matmuls.
    rows = [
        cy * cz, -cy * sz, sy,
        cx * sz + sx * sy * cz, cx * cz - sx * sy * sz, -sx * cy,
        sx * sz - cx * sy * cz, sx * cz + cx * sy * sz, cx * cy,
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*angles.shape[:-1], 3, 3)


def rotation_matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`euler_to_rotation_matrix`: ``(B, 3, 3)`` → ``[rx, ry, rz]`` ``(B, 3)``.

    Returns ``ry`` in ``[-π/2, π/2]``; exact away from gimbal lock (``|ry| = π/2``).
    """
    ry = torch.atan2(R[..., 0, 2], torch.sqrt(R[..., 0, 0] ** 2 + R[..., 0, 1] ** 2))
    rx = torch.atan2(-R[..., 1, 2], R[..., 2, 2])
    rz = torch.atan2(-R[..., 0, 1], R[..., 0, 0])
    return torch.stack([rx, ry, rz], dim=-1)


def pose_vec_to_mat(vec: torch.Tensor, rotation: Rotation = "axisangle") -> torch.Tensor:
    """Pose vector ``(B, 6)`` = ``[t, r]`` to a rigid transform ``(B, 4, 4)``.

    Differentiable with finite gradients at zero rotation (kornia's axis-angle map switches to its
    Taylor expansion there).
    """
    _check_rotation(rotation)
    _check_shape("pose vector", vec, "(B, 6)", vec.dim() == 2 and vec.shape[1] == 6)
    t, r = vec[:, :3], vec[:, 3:]
    R = kconv.axis_angle_to_rotation_matrix(r) if rotation == "axisangle" else euler_to_rotation_matrix(r)
    top = torch.cat([R, t.unsqueeze(-1)], dim=-1)  # (B, 3, 4)
    bottom = vec.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(vec.shape[0], 1, 4)
    return torch.cat([top, bottom], dim=1)


def mat_to_pose_vec(T: torch.Tensor, rotation: Rotation = "axisangle") -> torch.Tensor:
    """Rigid transform ``(B, 4, 4)`` to pose vector ``(B, 6)`` = ``[t, r]`` (inverse of :func:`pose_vec_to_mat`)."""
    _check_rotation(rotation)
    _check_shape("T", T, "(B, 4, 4)", T.dim() == 3 and T.shape[1:] == (4, 4))
    R, t = T[:, :3, :3], T[:, :3, 3]
    if rotation == "axisangle":
        r = kconv.rotation_matrix_to_axis_angle(R.contiguous())
    else:
        r = rotation_matrix_to_euler(R)
    return torch.cat([t, r], dim=-1)


def invert_transform(T: torch.Tensor) -> torch.Tensor:
    """Closed-form inverse of rigid transforms ``(B, 4, 4)``: ``[Rᵀ | -Rᵀ t]``."""
    _check_shape("T", T, "(B, 4, 4)", T.dim() == 3 and T.shape[1:] == (4, 4))
    R_t = T[:, :3, :3].transpose(1, 2)
    t_inv = -R_t @ T[:, :3, 3:]
    out = torch.zeros_like(T)
    out[:, :3, :3] = R_t
    out[:, :3, 3:] = t_inv
    out[:, 3, 3] = 1.0
    return out


@lru_cache(maxsize=32)
def pixel_grid(height: int, width: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """Homogeneous pixel centres ``(3, H*W)`` = ``[u, v, 1]``, row-major; cached per size/device/dtype.

    The cached tensor is shared: treat it as read-only.
    """
    # A normal (non-inference) tensor even when first built under torch.inference_mode, so that a grid
    # cached during evaluation can still be used in training.
    with torch.inference_mode(False), torch.no_grad():
        v, u = torch.meshgrid(
            torch.arange(height, device=device, dtype=dtype),
            torch.arange(width, device=device, dtype=dtype),
            indexing="ij",
        )
        return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], dim=0)


def _geometry_dtype(tensor: torch.Tensor) -> torch.dtype:
    """fp32 for half/bf16 inputs: bf16 cannot even hold pixel indices above 256 exactly."""
    return tensor.dtype if tensor.dtype in (torch.float32, torch.float64) else torch.float32


def backproject(depth: torch.Tensor, K_inv: torch.Tensor) -> torch.Tensor:
    """Lift every pixel to a 3-D camera point: ``X = depth · K⁻¹ [u, v, 1]ᵀ``.

    Args:
        depth: ``(B, 1, H, W)`` depth along the optical axis (z).
        K_inv: ``(B, 3, 3)`` inverse intrinsics.

    Returns:
        ``(B, 3, H, W)`` camera-frame points.
    """
    _check_shape("depth", depth, "(B, 1, H, W)", depth.dim() == 4 and depth.shape[1] == 1)
    _check_shape("K_inv", K_inv, "(B, 3, 3)", K_inv.dim() == 3 and K_inv.shape[1:] == (3, 3))
    b, _, h, w = depth.shape
    dtype = _geometry_dtype(depth)
    with torch.autocast(depth.device.type, enabled=False):
        rays = K_inv.to(dtype) @ pixel_grid(h, w, depth.device, dtype)  # (B, 3, H*W)
        return rays.view(b, 3, h, w) * depth.to(dtype)


def project(points: torch.Tensor, K: torch.Tensor, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Transform camera points by ``T`` and project them with ``K``.

    Args:
        points: ``(B, 3, H, W)`` points in the target camera.
        K: ``(B, 3, 3)`` intrinsics of the destination camera.
        T: ``(B, 4, 4)`` target → destination transform.

    Returns:
        ``pix`` ``(B, H, W, 2)`` pixel coordinates ``(u, v)`` and ``z`` ``(B, 1, H, W)`` depth in the
        destination camera. Points with ``z`` below 1e-3 get ``pix`` computed with z clamped (mask them).
    """
    _check_shape("points", points, "(B, 3, H, W)", points.dim() == 4 and points.shape[1] == 3)
    _check_shape("K", K, "(B, 3, 3)", K.dim() == 3 and K.shape[1:] == (3, 3))
    _check_shape("T", T, "(B, 4, 4)", T.dim() == 3 and T.shape[1:] == (4, 4))
    b, _, h, w = points.shape
    dtype = _geometry_dtype(points)
    with torch.autocast(points.device.type, enabled=False):
        K, T = K.to(dtype), T.to(dtype)
        # Fold K into the transform: one (3x3)·(3xN) matmul plus a translation.
        KR = K @ T[:, :3, :3]
        Kt = K @ T[:, :3, 3:]
        cam = KR @ points.to(dtype).reshape(b, 3, -1) + Kt  # (B, 3, H*W)
        z = cam[:, 2:3]
        pix = cam[:, :2] / z.clamp(min=_MIN_Z)
    return pix.view(b, 2, h, w).permute(0, 2, 3, 1), z.view(b, 1, h, w)


def pixels_to_grid(pix: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel coordinates ``(B, H, W, 2)`` to ``grid_sample`` coordinates in ``[-1, 1]`` (align_corners=False)."""
    scale = pix.new_tensor([2.0 / width, 2.0 / height])
    return (pix + 0.5) * scale - 1.0


def sample_with_grid(source: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Bilinearly sample ``source`` ``(B, C, h, w)`` at ``grid`` ``(B, H, W, 2)`` → ``(B, C, H, W)``.

    Uses the same settings as :func:`view_synthesis` (border padding, align_corners=False), so a
    source depth map sampled with ``WarpResult.grid`` lines up with the warped image.
    """
    return F.grid_sample(
        source, grid.to(source.dtype), mode="bilinear", padding_mode="border", align_corners=False
    )


@dataclass
class WarpResult:
    """Output of :func:`view_synthesis`.

    Attributes:
        warped: ``(B, C, H, W)`` source resampled into the target view.
        grid: ``(B, H, W, 2)`` normalised sampling coordinates (``[-1, 1]`` inside the image).
        valid: ``(B, 1, H, W)`` bool, projects inside the source image and in front of its camera.
        projected_depth: ``(B, 1, H, W)`` z of the target points in the source camera.
    """

    warped: torch.Tensor
    grid: torch.Tensor
    valid: torch.Tensor
    projected_depth: torch.Tensor


def view_synthesis(
    source: torch.Tensor,
    target_depth: torch.Tensor,
    T: torch.Tensor,
    K: torch.Tensor,
    K_inv: torch.Tensor | None = None,
) -> WarpResult:
    """Reconstruct the target view from ``source`` using the target depth and ``T_target→source``.

    Args:
        source: ``(B, C, H, W)`` source image (or any map) at the target's resolution.
        target_depth: ``(B, 1, H, W)`` depth of the target view.
        T: ``(B, 4, 4)`` target → source transform.
        K: ``(B, 3, 3)`` intrinsics (shared by both views).
        K_inv: optional precomputed ``K⁻¹``.

    Returns:
        :class:`WarpResult`.
    """
    _check_shape("source", source, "(B, C, H, W)", source.dim() == 4)
    _check_shape(
        "target_depth",
        target_depth,
        f"(B, 1, H, W) = ({source.shape[0]}, 1, {source.shape[2]}, {source.shape[3]}) to match source",
        target_depth.dim() == 4
        and target_depth.shape[1] == 1
        and target_depth.shape[0] == source.shape[0]
        and target_depth.shape[2:] == source.shape[2:],
    )
    if K_inv is None:
        K_inv = torch.linalg.inv(K.float() if K.dtype in (torch.float16, torch.bfloat16) else K)
    h, w = source.shape[2:]
    pix, z = project(backproject(target_depth, K_inv), K, T)
    grid = pixels_to_grid(pix, h, w)
    valid = (grid.abs() <= 1.0).all(dim=-1).unsqueeze(1) & (z > _MIN_Z)
    return WarpResult(warped=sample_with_grid(source, grid), grid=grid, valid=valid, projected_depth=z)


#: The depth net's range ``(min_depth, max_depth)`` in metres (Monodepth2's; the default of every config).
DEPTH_RANGE: tuple[float, float] = (0.1, 100.0)


def disp_to_depth(
    disp: torch.Tensor, min_depth: float = DEPTH_RANGE[0], max_depth: float = DEPTH_RANGE[1]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sigmoid disparity in ``[0, 1]`` → ``(scaled_disp, depth)``, depth in ``[min_depth, max_depth]``
    (Monodepth2's scaling: ``scaled_disp = 1/max + (1/min − 1/max)·disp``, ``depth = 1/scaled_disp``).

    Args:
        disp: ``(B, 1, H, W)`` sigmoid output of the depth net.
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(f"need 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}")
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    return scaled_disp, 1.0 / scaled_disp


def depth_to_disp(
    depth: torch.Tensor, min_depth: float = DEPTH_RANGE[0], max_depth: float = DEPTH_RANGE[1]
) -> torch.Tensor:
    """Metric depth → the depth net's sigmoid disparity in ``[0, 1]`` (the inverse of :func:`disp_to_depth`).

    Depth is clamped to ``[min_depth, max_depth]``; invalid pixels (``depth <= 0``, e.g. sky) become 0,
    i.e. ``max_depth``, what the depth net outputs for the far range.

    Args:
        depth: ``(..., H, W)`` metres, 0 = invalid.
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(f"need 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}")
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    valid = depth > 0
    scaled = 1.0 / depth.clamp(min=min_depth, max=max_depth)
    disp = (scaled - min_disp) / (max_disp - min_disp)
    return torch.where(valid, disp, torch.zeros_like(disp))
