"""SelfSupervisedLoss tests on scenes whose true depth and motion are known exactly."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from fusionvo.geometry import pose_vec_to_mat
from fusionvo.losses import (
    LossOutput,
    SelfSupervisedLoss,
    SSIMReference,
    box_mean3x3,
    channel_exchange_regulariser,
    geometric_consistency,
    photometric_error,
    smoothness_loss,
    ssim,
)

B, H, W = 2, 32, 96
FOCAL = 100.0
SCALES = 4
MIN_DEPTH, MAX_DEPTH = 0.1, 100.0


def _K(batch: int = B) -> torch.Tensor:
    K = torch.tensor([[FOCAL, 0.0, (W - 1) / 2], [0.0, FOCAL, (H - 1) / 2], [0.0, 0.0, 1.0]])
    return K.expand(batch, 3, 3).clone()


def _texture(u: torch.Tensor, v: torch.Tensor, phase: float = 0.0) -> torch.Tensor:
    """Smooth RGB texture ``(3, H, W)`` at continuous pixel coordinates."""
    r = 0.5 + 0.25 * torch.sin(0.45 * u + 0.3 * v + phase) + 0.1 * torch.cos(0.13 * u - 0.7 * v)
    g = 0.5 + 0.2 * torch.cos(0.31 * u - 0.5 * v + 2 * phase) + 0.1 * torch.sin(0.9 * v)
    b = 0.5 + 0.2 * torch.sin(0.6 * u + 0.2 * v + 1.0) * torch.cos(0.25 * v + phase)
    return torch.stack([r, g, b])


def _pixels() -> tuple[torch.Tensor, torch.Tensor]:
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij"
    )
    return u, v


def _disp_for_depth(depth: float, size: tuple[int, int], batch: int = B) -> torch.Tensor:
    """The sigmoid disparity that decodes to ``depth`` (inverse of Monodepth2's disp → depth)."""
    disp = (1.0 / depth - 1.0 / MAX_DEPTH) / (1.0 / MIN_DEPTH - 1.0 / MAX_DEPTH)
    return torch.full((batch, 1, *size), disp)


def _disp_pyramid(depth: float, batch: int = B) -> list[torch.Tensor]:
    return [_disp_for_depth(depth, (H >> s, W >> s), batch) for s in range(SCALES)]


def _pose(vec: list[float], batch: int = B) -> torch.Tensor:
    return pose_vec_to_mat(torch.tensor([vec]).expand(batch, 6))


def _lateral_scene(shift_px: float = 2.0, depth: float = 5.0) -> dict:
    """Fronto-parallel plane at ``depth``; the source camera is shifted so pixels move by ``shift_px``.

    With ``T_target→source = [tx, 0, 0]``, a target pixel u lands at ``u + f·tx/depth`` in the source, so
    ``source(u) = texture(u − shift)`` makes the exact warp reproduce the target.
    """
    u, v = _pixels()
    target = _texture(u, v).expand(B, 3, H, W).clone()
    source = _texture(u - shift_px, v).expand(B, 3, H, W).clone()
    pose = _pose([shift_px * depth / FOCAL, 0, 0, 0, 0, 0])
    return {"target": target, "source": source, "pose": pose, "depth": depth}


def _run(loss: SelfSupervisedLoss, target, sources, tdisps, sdisps, poses, **kw) -> LossOutput:
    return loss(target, sources, tdisps, sdisps, poses, _K(target.shape[0]), **kw)


def test_identical_images_identity_pose_give_zero_photometric() -> None:
    torch.manual_seed(0)
    img = _texture(*_pixels()).expand(B, 3, H, W).clone()
    for automask in (True, False):
        out = _run(
            SelfSupervisedLoss(automask=automask),
            img,
            [img, img],
            _disp_pyramid(5.0),
            [_disp_pyramid(5.0), _disp_pyramid(5.0)],
            [_pose([0.0] * 6), _pose([0.0] * 6)],
        )
        # Only the 1e-5 tie-breaking noise (automask) or float rounding remains.
        assert abs(out.photometric.item()) < 5e-5
        assert out.geometric.item() < 1e-5  # same depth everywhere, no motion


def test_true_motion_beats_wrong_motion_and_automask_masks_static_pixels() -> None:
    torch.manual_seed(0)
    scene = _lateral_scene()
    target, source = scene["target"], scene["source"]
    # A patch that moves with the camera (e.g. a car ahead): identical in source and target.
    source[:, :, 10:22, 40:60] = target[:, :, 10:22, 40:60]
    loss = SelfSupervisedLoss()
    args = (_disp_pyramid(scene["depth"]), [_disp_pyramid(scene["depth"])])
    good = _run(loss, target, [source], args[0], args[1], [scene["pose"]])
    wrong = _run(loss, target, [source], args[0], args[1], [_pose([0.3, 0, 0, 0, 0, 0])])
    assert good.photometric.item() < 0.5 * wrong.photometric.item()

    mask = good.automask
    assert mask.shape == (B, 1, H, W) and mask.dtype == torch.float32
    # Static patch interior (away from the 3x3 SSIM window and the 2 px warp): masked out.
    assert (mask[:, :, 12:20, 44:56] == 0).all()
    # Textured, correctly warped background (away from the patch and the left border): kept.
    background = mask[:, :, :, 3:36]
    assert background.mean().item() > 0.95
    # The warped source at scale 0 reproduces the target on the background.
    warped = good.warped[0]
    assert warped.shape == (B, 3, H, W) and not warped.requires_grad
    assert (warped - target)[:, :, 2:-2, 3:36].abs().mean().item() < 2e-3


def test_per_pixel_minimum_over_sources() -> None:
    """Each source is correct on one half only (occlusion): the minimum keeps only the correct half."""
    img = _texture(*_pixels()).expand(B, 3, H, W).clone()
    noise = torch.rand(B, 3, H, W, generator=torch.Generator().manual_seed(1))
    left_ok, right_ok = img.clone(), img.clone()
    left_ok[..., W // 2 :] = noise[..., W // 2 :]
    right_ok[..., : W // 2] = noise[..., : W // 2]
    ident = [_pose([0.0] * 6)] * 2
    loss = SelfSupervisedLoss(automask=False)
    both = _run(loss, img, [left_ok, right_ok], _disp_pyramid(5.0), [_disp_pyramid(5.0)] * 2, ident)
    single = _run(loss, img, [left_ok], _disp_pyramid(5.0), [_disp_pyramid(5.0)], ident[:1])
    # Only the two columns next to the seam (SSIM window) are imperfect.
    assert both.photometric.item() < 0.02
    assert single.photometric.item() > 5 * both.photometric.item()
    # Elementwise check of the minimum against the per-source errors.
    e_left, e_right = photometric_error(left_ok, img), photometric_error(right_ok, img)
    expected = torch.minimum(e_left, e_right).mean()
    assert both.photometric.item() == pytest.approx(expected.item(), rel=1e-4)


def test_box_mean_and_its_hand_written_backward_match_avg_pool() -> None:
    gen = torch.Generator().manual_seed(3)
    x = torch.rand(2, 3, 7, 9, generator=gen, dtype=torch.float64, requires_grad=True)
    reference = torch.nn.functional.avg_pool2d(x, 3, stride=1)
    out = box_mean3x3(x)
    assert out.shape == (2, 3, 5, 7) and torch.allclose(out, reference, atol=1e-12)
    weights = torch.rand(out.shape, generator=gen, dtype=torch.float64)
    (grad,) = torch.autograd.grad((out * weights).sum(), x)
    (expected,) = torch.autograd.grad((reference * weights).sum(), x)
    assert torch.allclose(grad, expected, atol=1e-12)
    assert grad[0, 0, 0, 0] == pytest.approx(weights[0, 0, 0, 0].item() / 9)  # a corner sits in one window
    assert torch.autograd.gradcheck(box_mean3x3, (x[:1, :1].detach().requires_grad_(),))


def test_ssim_matches_hand_computed_window() -> None:
    gen = torch.Generator().manual_seed(2)
    x, y = torch.rand(1, 1, 6, 7, generator=gen), torch.rand(1, 1, 6, 7, generator=gen)
    s = ssim(x, y)
    c1, c2 = 0.01**2, 0.03**2

    def window_ssim(wx: torch.Tensor, wy: torch.Tensor) -> float:
        mx, my = wx.mean(), wy.mean()
        vx, vy = ((wx - mx) ** 2).mean(), ((wy - my) ** 2).mean()
        cxy = ((wx - mx) * (wy - my)).mean()
        return ((2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2))).item()

    # Interior window centred at (3, 4).
    assert s[0, 0, 3, 4].item() == pytest.approx(window_ssim(x[0, 0, 2:5, 3:6], y[0, 0, 2:5, 3:6]), rel=1e-4)
    # Reflection padding at the corner: the window at (0, 0) uses rows and columns [1, 0, 1].
    idx = torch.tensor([1, 0, 1])
    corner = window_ssim(x[0, 0][idx][:, idx], y[0, 0][idx][:, idx])
    assert s[0, 0, 0, 0].item() == pytest.approx(corner, rel=1e-4)
    assert torch.allclose(ssim(x, x), torch.ones_like(x), atol=1e-5)
    # Photometric error of identical images is zero; of different ones it is in (0, 1].
    assert photometric_error(x.expand(1, 3, 6, 7), x.expand(1, 3, 6, 7)).abs().max().item() < 1e-6
    err = photometric_error(x.expand(1, 3, 6, 7), y.expand(1, 3, 6, 7))
    assert err.shape == (1, 1, 6, 7) and (err > 0).all() and (err <= 1).all()


def test_ssim_with_reused_target_statistics_matches_the_five_statistic_formula() -> None:
    """SSIMReference reuses the target's window statistics; values and both gradients stay those of the
    textbook formula over five pooled statistics."""
    gen = torch.Generator().manual_seed(5)
    x = torch.rand(2, 3, 9, 11, generator=gen, dtype=torch.float64).requires_grad_()
    y = torch.rand(2, 3, 9, 11, generator=gen, dtype=torch.float64).requires_grad_()

    def five_statistics(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        pool = lambda t: F.avg_pool2d(F.pad(t, (1, 1, 1, 1), mode="reflect"), 3, 1)  # noqa: E731
        ma, mb = pool(a), pool(b)
        va, vb, cov = pool(a * a) - ma**2, pool(b * b) - mb**2, pool(a * b) - ma * mb
        c1, c2 = 0.01**2, 0.03**2
        return (2 * ma * mb + c1) * (2 * cov + c2) / ((ma**2 + mb**2 + c1) * (va + vb + c2))

    expected = five_statistics(x, y)
    weights = torch.rand(expected.shape, generator=gen, dtype=torch.float64)
    gx, gy = torch.autograd.grad((expected * weights).sum(), (x, y))
    for target in (y, SSIMReference.of(y)):
        got = ssim(x, target)
        assert torch.allclose(got, expected, atol=1e-12)
        hx, hy = torch.autograd.grad((got * weights).sum(), (x, y))
        assert torch.allclose(hx, gx, atol=1e-12) and torch.allclose(hy, gy, atol=1e-12)
    # one reference serves several predictions; a mismatched one is refused by shape
    ref = SSIMReference.of(y.detach())
    assert torch.allclose(photometric_error(x, ref), photometric_error(x, y), atol=1e-12)
    with pytest.raises(ValueError, match=r"reference image has \(2, 3, 9, 11\)"):
        ssim(x[:1], ref)


def test_regulariser_matches_hand_value() -> None:
    g1 = torch.tensor([0.5, -0.1, 0.02])  # mean 0.14
    g2 = torch.tensor([1.0, 0.0])  # mean 0.5
    # |γ| sums: 0.62 and 1.0; |γ − mean| sums: 0.36 + 0.24 + 0.12 = 0.72 and 1.0.
    expected = (0.62 - 0.1 * 0.72) + (1.0 - 0.1 * 1.0)
    assert channel_exchange_regulariser([g1, g2], alpha=0.1).item() == pytest.approx(expected, rel=1e-6)
    assert channel_exchange_regulariser([g1], alpha=0.0).item() == pytest.approx(0.62, rel=1e-6)
    empty = channel_exchange_regulariser([], alpha=0.1)
    assert isinstance(empty, torch.Tensor) and empty.shape == () and empty.item() == 0.0
    with pytest.raises(ValueError, match=r"bn_scales\[0\] must be a non-empty 1-D tensor"):
        channel_exchange_regulariser([torch.ones(2, 2)], alpha=0.1)

    # Inside the loss: total = L_p + λ1 L_gc + λ2 L_s + λ3 L_r exactly.
    scene = _lateral_scene()
    loss = SelfSupervisedLoss(lambda_reg=2e-5)
    out = _run(
        loss, scene["target"], [scene["source"]], _disp_pyramid(5.0), [_disp_pyramid(5.0)], [scene["pose"]],
        bn_scales=[g1, g2],
    )  # fmt: skip
    assert out.regulariser.item() == pytest.approx(expected, rel=1e-6)
    recomposed = out.photometric + 1e-2 * out.geometric + 1e-3 * out.smoothness + 2e-5 * out.regulariser
    assert out.total.item() == pytest.approx(recomposed.item(), rel=1e-6)


def test_geometric_term_zero_when_consistent_positive_otherwise() -> None:
    torch.manual_seed(0)
    img = _texture(*_pixels()).expand(B, 3, H, W).clone()
    forward = _pose([0.0, 0.0, -0.5, 0.0, 0.0, 0.0])  # source camera 0.5 m ahead
    loss = SelfSupervisedLoss(automask=False)
    target_disps = _disp_pyramid(5.0)
    # Target points at z = 5 are at z = 4.5 in the source camera: a source depth of 4.5 is consistent.
    consistent = _run(loss, img, [img], target_disps, [_disp_pyramid(4.5)], [forward])
    assert consistent.geometric.item() < 1e-5
    inconsistent = _run(loss, img, [img], target_disps, [_disp_pyramid(6.0)], [forward])
    assert inconsistent.geometric.item() == pytest.approx(1.5 / 10.5, rel=1e-3)
    # Unit function: symmetric, bounded, zero on the diagonal.
    a, b = torch.tensor([2.0, 3.0]), torch.tensor([3.0, 3.0])
    assert torch.allclose(geometric_consistency(a, b), torch.tensor([0.2, 0.0]))
    assert torch.isfinite(geometric_consistency(torch.tensor([-1.0]), torch.tensor([1.0]))).all()


def test_geometric_takes_minimum_over_sources() -> None:
    img = _texture(*_pixels()).expand(B, 3, H, W).clone()
    forward, backward = _pose([0, 0, -0.5, 0, 0, 0]), _pose([0, 0, 0.5, 0, 0, 0])
    loss = SelfSupervisedLoss(automask=False)
    # Source t+1 (ahead) is consistent (4.5) but zooms in, so it misses the target's border; source t-1
    # (behind, true depth 5.5) sees everything but is inconsistent (8). Minimum: 0 where t+1 sees the
    # pixel, |5.5 − 8| / 13.5 on the border only t-1 sees.
    out = _run(
        loss,
        img,
        [img, img],
        _disp_pyramid(5.0),
        [_disp_pyramid(4.5), _disp_pyramid(8.0)],
        [forward, backward],
    )
    u, v = _pixels()
    zoom = 5.0 / 4.5
    seen_ahead = ((u - (W - 1) / 2).abs() * zoom <= W / 2) & ((v - (H - 1) / 2).abs() * zoom <= H / 2)
    assert 0.1 < 1 - seen_ahead.float().mean().item() < 0.3
    expected = (1 - seen_ahead.float().mean().item()) * 2.5 / 13.5
    assert out.geometric.item() == pytest.approx(expected, rel=1e-3)


def test_smoothness_edge_aware_and_scale_invariant() -> None:
    flat_img = torch.full((1, 3, 16, 16), 0.5)
    edge_img = flat_img.clone()
    edge_img[..., 8:] = 1.0
    step = torch.full((1, 1, 16, 16), 0.2)
    step[..., 8:] = 0.4
    assert smoothness_loss(torch.full((1, 1, 16, 16), 0.3), flat_img).item() == pytest.approx(0.0, abs=1e-7)
    on_flat = smoothness_loss(step, flat_img)
    on_edge = smoothness_loss(step, edge_img)
    # d* = d / mean(d) = 0.2/0.3 → 0.4/0.3: one jump of 2/3 per row over 15 x-differences per row.
    assert on_flat.item() == pytest.approx((2 / 3) / 15, rel=1e-4)
    assert on_edge.item() == pytest.approx((2 / 3) / 15 * math.exp(-0.5), rel=1e-4)
    assert smoothness_loss(step * 3, flat_img).item() == pytest.approx(on_flat.item(), rel=1e-5)


def test_gradients_reach_disparities_pose_and_bn_scales() -> None:
    torch.manual_seed(0)
    scene = _lateral_scene()
    pose_vec = (
        torch.tensor([[0.12, 0.01, -0.05, 0.01, -0.02, 0.005]]).expand(B, 6).clone().requires_grad_(True)
    )
    tdisps = [(d + 0.01 * torch.rand_like(d)).requires_grad_(True) for d in _disp_pyramid(5.0)]
    sdisps = [(d * 1.1).requires_grad_(True) for d in _disp_pyramid(5.0)]
    gammas = [torch.tensor([0.3, -0.2, 0.05], requires_grad=True)]
    out = _run(
        SelfSupervisedLoss(), scene["target"], [scene["source"]], tdisps, [sdisps],
        [pose_vec_to_mat(pose_vec)], bn_scales=gammas,
    )  # fmt: skip
    out.total.backward()
    for name, t in [("pose", pose_vec), ("gamma", gammas[0])] + [
        (f"tdisp{s}", d) for s, d in enumerate(tdisps)
    ]:
        assert t.grad is not None and torch.isfinite(t.grad).all(), name
        assert t.grad.abs().sum().item() > 0, name
    for s, d in enumerate(sdisps):  # through the geometric term only
        assert d.grad is not None and d.grad.abs().sum().item() > 0, f"sdisp{s}"
    # Rotation components get gradient too.
    assert pose_vec.grad[:, 3:].abs().sum().item() > 0


def test_every_output_field_finite() -> None:
    torch.manual_seed(0)
    scene = _lateral_scene()
    pyramid = [
        torch.nn.functional.interpolate(scene["target"], size=(H >> s, W >> s), mode="area") for s in range(4)
    ]
    out = _run(
        SelfSupervisedLoss(), scene["target"], [scene["source"], scene["source"]], _disp_pyramid(7.0),
        [_disp_pyramid(7.0), _disp_pyramid(3.0)], [scene["pose"], _pose([0, 0, 0.3, 0, 0.01, 0])],
        target_pyramid=pyramid,
    )  # fmt: skip
    for field in ("total", "photometric", "geometric", "smoothness", "regulariser"):
        value = getattr(out, field)
        assert value.shape == () and torch.isfinite(value), field
    assert out.regulariser.item() == 0.0
    assert out.geometric.item() > 0
    assert len(out.warped) == 2 and all(w.shape == (B, 3, H, W) for w in out.warped)
    assert out.automask.shape == (B, 1, H, W) and not out.automask.requires_grad


def test_bad_inputs_raise_clear_errors() -> None:
    scene = _lateral_scene()
    loss = SelfSupervisedLoss()
    t, s, p = scene["target"], scene["source"], scene["pose"]
    td, sd = _disp_pyramid(5.0), [_disp_pyramid(5.0)]
    with pytest.raises(ValueError, match=r"one pose per source \(1\), got 2"):
        loss(t, [s], td, sd, [p, p], _K())
    with pytest.raises(ValueError, match=r"K must have shape \(2, 3, 3\)"):
        loss(t, [s], td, sd, [p], torch.eye(3))
    with pytest.raises(ValueError, match=r"target must be an RGB image \(B, 3, H, W\)"):
        loss(t[:, :1], [s], td, sd, [p], _K())
    with pytest.raises(ValueError, match=r"sources\[0\] must have shape"):
        loss(t, [s[:, :, :16]], td, sd, [p], _K())
    with pytest.raises(ValueError, match="target_disps must hold at least 4 scales, got 3"):
        loss(t, [s], td[:3], sd, [p], _K())
    with pytest.raises(ValueError, match=r"expected source_disps for each of the 1 sources"):
        loss(t, [s], td, [], [p], _K())
    with pytest.raises(ValueError, match=r"target_pyramid\[1\] must have shape"):
        loss(t, [s], td, sd, [p], _K(), target_pyramid=[t, t, t, t])
    with pytest.raises(ValueError, match="ssim_weight must be in"):
        SelfSupervisedLoss(ssim_weight=1.5)


def test_loss_smoothness_uses_each_scale_divided_by_two_to_the_scale() -> None:
    flat = torch.full((B, 3, H, W), 0.5)  # no image edges: weights exp(0) = 1
    tdisps = []
    for s in range(SCALES):
        disp = torch.full((B, 1, H >> s, W >> s), 0.2)
        disp[..., (W >> s) // 2 :] = 0.4
        tdisps.append(disp)
    out = _run(SelfSupervisedLoss(), flat, [flat], tdisps, [_disp_pyramid(5.0)], [_pose([0.0] * 6)])
    # One normalised jump of 0.2 / 0.3 per row among (w_s − 1) x-differences; no y-differences.
    expected = sum((2 / 3) / ((W >> s) - 1) / 2**s for s in range(SCALES)) / SCALES
    assert out.smoothness.item() == pytest.approx(expected, rel=1e-4)


def test_a_single_scale_loss_reads_the_finest_disparity_only() -> None:
    flat = torch.full((B, 3, H, W), 0.5)
    fine = torch.full((B, 1, H, W), 0.2)
    fine[..., W // 2 :] = 0.4
    # coarser scales that would poison every term if they were read
    tdisps = [fine] + [torch.full((B, 1, H >> s, W >> s), float("nan")) for s in range(1, SCALES)]
    sdisps = [[_disp_pyramid(5.0)[0]] + tdisps[1:]]
    out = _run(SelfSupervisedLoss(num_scales=1), flat, [flat], tdisps, sdisps, [_pose([0.0] * 6)])
    assert torch.isfinite(out.total)
    assert out.smoothness.item() == pytest.approx((2 / 3) / (W - 1), rel=1e-4)
    with pytest.raises(ValueError, match="num_scales must be >= 1, got 0"):
        SelfSupervisedLoss(num_scales=0)
