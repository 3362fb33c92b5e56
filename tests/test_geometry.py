"""Geometry tests against an analytically rendered textured plane seen from two known poses."""

from __future__ import annotations

import math

import kornia.geometry.conversions as kconv
import pytest
import torch

from fusionvo.geometry import (
    WarpResult,
    backproject,
    euler_to_rotation_matrix,
    invert_transform,
    mat_to_pose_vec,
    pixel_grid,
    pose_vec_to_mat,
    project,
    sample_with_grid,
    view_synthesis,
)

H, W = 64, 192
# Focal ~ KITTI's field of view at this size; principal point at the image centre in the
# integer-pixel-centre convention.
K1 = torch.tensor(
    [[120.0, 0.0, (W - 1) / 2], [0.0, 120.0, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64
)
# Tilted plane n·X = c in target-camera coordinates (depth between ~5 and ~7 m in view).
PLANE_N = torch.tensor([0.12, -0.3, 1.0], dtype=torch.float64)
PLANE_C = 6.0
# A plausible forward motion with a little rotation: T_target→source.
TRUE_POSE = torch.tensor([[-0.08, 0.02, -0.45, 0.01, -0.03, 0.015]], dtype=torch.float64)


def _texture(X: torch.Tensor) -> torch.Tensor:
    """Smooth, non-periodic-looking RGB solid texture at 3-D points ``(..., 3)`` → ``(..., 3)`` in [0, 1]."""
    x, y, z = X.unbind(-1)
    r = 0.5 + 0.2 * torch.sin(3.1 * x + 1.7 * z) + 0.1 * torch.cos(5.3 * y - 0.9 * x) + 0.04 * x
    g = 0.5 + 0.2 * torch.cos(2.3 * x - 4.1 * y + 0.5) + 0.1 * torch.sin(1.3 * z + 2.9 * y)
    b = 0.5 + 0.15 * torch.sin(4.7 * x * 0.5 + 2.2 * y + 1.1 * z) + 0.1 * torch.cos(0.7 * x + 0.3)
    return torch.stack([r, g, b], dim=-1).clamp(0.0, 1.0)


def render_plane(T_target_to_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Render image ``(1, 3, H, W)`` and z-depth ``(1, 1, H, W)`` of the plane from a camera.

    The camera sees target-frame points as ``X_cam = T · X_target``; each pixel's ray is intersected
    with the plane analytically and the texture is evaluated at the hit point.
    """
    cam_to_target = invert_transform(T_target_to_cam)[0]
    R, o = cam_to_target[:3, :3], cam_to_target[:3, 3]
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    rays_cam = torch.stack([(u - K1[0, 2]) / K1[0, 0], (v - K1[1, 2]) / K1[1, 1], torch.ones_like(u)], dim=-1)
    rays = rays_cam @ R.T  # directions in the target frame, still z_cam = 1 per unit step
    s = (PLANE_C - PLANE_N @ o) / (rays @ PLANE_N)  # ray parameter = z in the camera
    hit = o + s.unsqueeze(-1) * rays
    image = _texture(hit).permute(2, 0, 1).unsqueeze(0)
    return image.float(), s.view(1, 1, H, W).float()


@pytest.fixture(scope="module")
def scene() -> dict[str, torch.Tensor]:
    T = pose_vec_to_mat(TRUE_POSE, "axisangle")
    target, target_depth = render_plane(torch.eye(4, dtype=torch.float64).unsqueeze(0))
    source, source_depth = render_plane(T)
    assert (target_depth > 4.0).all() and (target_depth < 8.0).all()
    return {
        "T": T.float(),
        "target": target,
        "target_depth": target_depth,
        "source": source,
        "source_depth": source_depth,
        "K": K1.float().unsqueeze(0),
    }


def _warp_error(scene: dict[str, torch.Tensor], T: torch.Tensor) -> float:
    res = view_synthesis(scene["source"], scene["target_depth"], T, scene["K"])
    valid = res.valid.expand_as(res.warped)
    return (res.warped - scene["target"]).abs()[valid].mean().item()


def test_true_pose_and_depth_reproduce_target(scene: dict[str, torch.Tensor]) -> None:
    res = view_synthesis(scene["source"], scene["target_depth"], scene["T"], scene["K"])
    assert isinstance(res, WarpResult)
    assert res.warped.shape == (1, 3, H, W) and res.grid.shape == (1, H, W, 2)
    assert res.valid.shape == (1, 1, H, W) and res.projected_depth.shape == (1, 1, H, W)
    # Forward motion: most of the target is visible in the source, but the border is not.
    frac_valid = res.valid.float().mean().item()
    assert 0.6 < frac_valid < 1.0
    err = _warp_error(scene, scene["T"])
    # Tight enough to catch a half-pixel slip in the grid convention (that gives ~0.0055 here).
    assert err < 0.002, err
    # Baseline: not warping at all is far worse, so the test above is meaningful.
    identity_err = (scene["source"] - scene["target"]).abs().mean().item()
    assert identity_err > 10 * err


def test_error_grows_with_pose_perturbation(scene: dict[str, torch.Tensor]) -> None:
    base = mat_to_pose_vec(scene["T"], "axisangle")
    for component, steps in (
        (0, [0.01, 0.03, 0.08, 0.2]),
        (2, [0.05, 0.15, 0.4, 1.0]),
        (4, [0.002, 0.006, 0.015, 0.04]),
    ):
        errors = [_warp_error(scene, scene["T"])]
        for step in steps:
            vec = base.clone()
            vec[0, component] += step
            errors.append(_warp_error(scene, pose_vec_to_mat(vec, "axisangle")))
        assert all(a < b for a, b in zip(errors, errors[1:])), (component, errors)


def test_projected_depth_matches_source_depth(scene: dict[str, torch.Tensor]) -> None:
    res = view_synthesis(scene["source"], scene["target_depth"], scene["T"], scene["K"])
    sampled = sample_with_grid(scene["source_depth"], res.grid)
    rel = ((sampled - res.projected_depth).abs() / res.projected_depth)[res.valid]
    assert rel.mean().item() < 1e-3
    # And the source depth really differs from the target depth (the camera moved ~0.45 m).
    assert (res.projected_depth - scene["target_depth"])[res.valid].abs().mean().item() > 0.3


@pytest.mark.parametrize("rotation", ["axisangle", "euler"])
def test_pose_round_trip(rotation: str) -> None:
    gen = torch.Generator().manual_seed(0)
    vec = torch.rand(64, 6, generator=gen, dtype=torch.float64) * 2 - 1
    vec[:, 3:] *= 1.4  # rotations up to ~80° per axis: away from π (axis-angle) and gimbal lock (Euler)
    vec[0] = 0.0  # exactly zero rotation and translation
    T = pose_vec_to_mat(vec, rotation)
    R = T[:, :3, :3]
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand_as(R), atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(64, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(T[:, 3], torch.tensor([0, 0, 0, 1.0], dtype=torch.float64).expand(64, 4))
    assert torch.allclose(mat_to_pose_vec(T, rotation), vec, atol=1e-6)


def test_euler_convention_is_rx_ry_rz() -> None:
    angles = torch.tensor([[0.3, -0.5, 0.9], [-1.1, 0.2, 0.05]], dtype=torch.float64)
    zeros = torch.zeros_like(angles[:, 0])
    rx = kconv.axis_angle_to_rotation_matrix(torch.stack([angles[:, 0], zeros, zeros], -1))
    ry = kconv.axis_angle_to_rotation_matrix(torch.stack([zeros, angles[:, 1], zeros], -1))
    rz = kconv.axis_angle_to_rotation_matrix(torch.stack([zeros, zeros, angles[:, 2]], -1))
    assert torch.allclose(euler_to_rotation_matrix(angles), rx @ ry @ rz, atol=1e-12)
    assert not torch.allclose(euler_to_rotation_matrix(angles), rz @ ry @ rx, atol=1e-3)


@pytest.mark.parametrize("rotation", ["axisangle", "euler"])
def test_gradients_finite_at_zero_pose(rotation: str) -> None:
    vec = torch.zeros(2, 6, requires_grad=True)
    T = pose_vec_to_mat(vec, rotation)
    weights = torch.randn(2, 4, 4, generator=torch.Generator().manual_seed(1))
    (T * weights).sum().backward()
    assert torch.isfinite(vec.grad).all()
    # d(R)/d(r) at 0 is the skew-symmetric generator: the rotation gradient is not zero.
    assert vec.grad[:, 3:].abs().sum() > 0
    # Translation gradient is exactly the weight on the translation column.
    assert torch.allclose(vec.grad[:, :3], weights[:, :3, 3])
    vec2 = torch.zeros(1, 6, requires_grad=True)
    mat_to_pose_vec(pose_vec_to_mat(vec2, rotation), rotation).sum().backward()
    assert torch.isfinite(vec2.grad).all()


def test_warp_gradient_reaches_pose_and_depth(scene: dict[str, torch.Tensor]) -> None:
    vec = torch.zeros(1, 6, requires_grad=True)
    depth = scene["target_depth"].clone().requires_grad_(True)
    res = view_synthesis(scene["source"], depth, pose_vec_to_mat(vec), scene["K"])
    (res.warped - scene["target"]).abs().mean().backward()
    assert torch.isfinite(vec.grad).all() and vec.grad.abs().sum() > 0
    assert torch.isfinite(depth.grad).all() and depth.grad.abs().sum() > 0


def test_invert_transform_exact() -> None:
    vec = torch.randn(8, 6, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    T = pose_vec_to_mat(vec)
    eye = torch.eye(4, dtype=torch.float64).expand(8, 4, 4)
    assert torch.allclose(invert_transform(T) @ T, eye, atol=1e-12)
    assert torch.allclose(T @ invert_transform(T), eye, atol=1e-12)
    assert torch.allclose(invert_transform(T), torch.linalg.inv(T), atol=1e-12)


def test_projection_of_backprojection_is_pixel_grid() -> None:
    depth = torch.rand(2, 1, H, W, generator=torch.Generator().manual_seed(3)) * 50 + 0.5
    K = K1.float().expand(2, 3, 3)
    pix, z = project(backproject(depth, torch.linalg.inv(K)), K, torch.eye(4).expand(2, 4, 4))
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij"
    )
    assert torch.allclose(pix, torch.stack([u, v], -1).expand(2, H, W, 2), atol=1e-3)
    assert torch.allclose(z, depth, rtol=1e-5)
    # Back-projected points lie at the given depth along the optical axis.
    points = backproject(depth, torch.linalg.inv(K))
    assert torch.allclose(points[:, 2:3], depth)


def test_identity_warp_and_grid_convention() -> None:
    img = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(4))
    res = view_synthesis(
        img, torch.full((1, 1, H, W), 3.0), torch.eye(4).unsqueeze(0), K1.float().unsqueeze(0)
    )
    assert torch.allclose(res.warped, img, atol=1e-4)
    assert res.valid.all()
    # align_corners=False: pixel centre u maps to (2u + 1) / W - 1.
    assert res.grid[0, 0, 0].tolist() == pytest.approx([1 / W - 1, 1 / H - 1], abs=1e-5)
    assert res.grid[0, -1, -1].tolist() == pytest.approx([1 - 1 / W, 1 - 1 / H], abs=1e-5)


def test_valid_mask_outside_and_behind() -> None:
    K = K1.float().unsqueeze(0)
    img = torch.rand(1, 3, H, W)
    depth = torch.full((1, 1, H, W), 5.0)
    # Sideways shift of 2.5 m at 5 m: half the field of view moves out of the image.
    shifted = view_synthesis(img, depth, pose_vec_to_mat(torch.tensor([[2.5, 0, 0, 0, 0, 0.0]])), K)
    u_src = torch.arange(W) + 120.0 * 2.5 / 5.0
    expected_cols = u_src <= W - 0.5
    assert torch.equal(shifted.valid[0, 0], expected_cols.expand(H, W))
    # Moving the camera 10 m forward puts every point 5 m behind it.
    behind = view_synthesis(img, depth, pose_vec_to_mat(torch.tensor([[0, 0, -10.0, 0, 0, 0]])), K)
    assert not behind.valid.any()
    assert torch.allclose(behind.projected_depth, torch.full_like(depth, -5.0))


def test_pixel_grid_cached_and_inference_safe() -> None:
    with torch.inference_mode():
        g = pixel_grid(8, 16, torch.device("cpu"), torch.float32)
    assert pixel_grid(8, 16, torch.device("cpu"), torch.float32) is g
    assert pixel_grid(8, 16, torch.device("cpu"), torch.float64) is not g
    assert not g.is_inference()
    # A grid first built under inference_mode still works in a training graph.
    K_inv = torch.eye(3).unsqueeze(0).requires_grad_(True)
    backproject(torch.ones(1, 1, 8, 16), K_inv).sum().backward()
    assert K_inv.grad is not None and math.isfinite(K_inv.grad.sum().item())


def test_bf16_autocast_keeps_pixel_precision(scene: dict[str, torch.Tensor]) -> None:
    with torch.autocast("cpu", dtype=torch.bfloat16):
        res = view_synthesis(scene["source"], scene["target_depth"].bfloat16(), scene["T"], scene["K"])
    ref = view_synthesis(scene["source"], scene["target_depth"], scene["T"], scene["K"])
    # bf16 depth has ~3 significant digits; the pixel maths itself must stay fp32.
    assert res.grid.dtype == torch.float32
    assert (res.grid - ref.grid).abs().max().item() * W / 2 < 0.1


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError, match=r"pose vector must have shape \(B, 6\)"):
        pose_vec_to_mat(torch.zeros(2, 7))
    with pytest.raises(ValueError, match="rotation must be one of"):
        pose_vec_to_mat(torch.zeros(2, 6), "quaternion")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="target_depth"):
        view_synthesis(
            torch.zeros(1, 3, 8, 16), torch.ones(1, 1, 8, 8), torch.eye(4)[None], torch.eye(3)[None]
        )
    with pytest.raises(ValueError, match=r"K must have shape \(B, 3, 3\)"):
        project(torch.zeros(1, 3, 4, 4), torch.eye(3), torch.eye(4)[None])
