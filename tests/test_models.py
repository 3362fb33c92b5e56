"""Networks: shapes, parameter counts, channel exchange, ImageNet loading, gradients, bf16, bad input."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

from conftest import DATA
from fusionvo.geometry import invert_transform, pose_vec_to_mat
from fusionvo.models import (
    POSE_NETS,
    ChannelExchange,
    DepthNet,
    ExchangeSpec,
    ResNetTrunk,
    build_pose_net,
    disp_to_depth,
    freeze,
    module_precision,
    set_precision,
)
from fusionvo.models.resnet import StreamBatchNorm2d

ENCODER_TSV = DATA / "reference_checkpoints" / "monodepth2_encoder.tsv"
H, W = 64, 192
NAMES = list(POSE_NETS)


def _frames(batch: int = 2, height: int = H, width: int = W, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Smooth-ish images in [0, 1] and disparities in (0, 1): rgb_t, rgb_s, disp_t, disp_s."""
    g = torch.Generator().manual_seed(seed)
    low = torch.rand(batch, 8, height // 8, width // 8, generator=g)
    up = nn.functional.interpolate(low, size=(height, width), mode="bilinear", align_corners=False)
    noise = 0.05 * torch.rand(batch, 8, height, width, generator=g)
    img = (up + noise).clamp(0, 1)
    return img[:, 0:3], img[:, 3:6], img[:, 6:7] * 0.5 + 0.05, img[:, 7:8] * 0.5 + 0.05


def _calibrate(net: nn.Module, run, steps: int = 2) -> nn.Module:
    """Give the batch norms realistic running statistics (cumulative average over a few batches)."""
    for m in net.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.reset_running_stats()
            m.momentum = None
    net.train()
    with torch.no_grad():
        for step in range(steps):
            run(net, step)
    return net.eval()


def _count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


# ------------------------------------------------------------------------------------ depth net
def test_depth_net_output_shapes_and_range():
    net = DepthNet().eval()
    rgb, *_ = _frames()
    with torch.no_grad():
        out = net(rgb)
    assert [tuple(d.shape) for d in out.disp] == [(2, 1, H >> s, W >> s) for s in range(4)]
    for d in out.disp:
        assert d.dtype == torch.float32
        assert float(d.min()) > 0 and float(d.max()) < 1


def test_depth_net_parameter_count():
    with torch.device("meta"):
        assert _count(DepthNet()) == 14_329_236


def test_disp_to_depth_maps_unit_interval_to_depth_range():
    disp = torch.tensor([0.0, 0.5, 1.0])
    scaled, depth = disp_to_depth(disp, 0.1, 100.0)
    torch.testing.assert_close(depth[[0, 2]], torch.tensor([100.0, 0.1]))
    torch.testing.assert_close(scaled, 1 / depth)
    assert 0.1 < float(depth[1]) < 100.0
    with pytest.raises(ValueError, match="min_depth"):
        disp_to_depth(disp, 1.0, 0.5)


# ------------------------------------------------------------------------------------ pose nets
@pytest.mark.parametrize("name", NAMES)
def test_pose_net_output_shape(name):
    net = build_pose_net(name, height=H, width=W).eval()
    with torch.no_grad():
        pose = net(*_frames())
    assert pose.shape == (2, 6) and pose.dtype == torch.float32
    assert torch.isfinite(pose).all() and float(pose.abs().max()) > 0


def test_mlf_output_at_full_resolution():
    net = build_pose_net("mlf", height=192, width=640).eval()
    with torch.no_grad():
        pose = net(*_frames(batch=1, height=192, width=640))
    assert pose.shape == (1, 6) and torch.isfinite(pose).all()


def test_parameter_counts_at_192x640():
    counts = {}
    with torch.device("meta"):
        for name in NAMES:
            for channels in (1, 3):
                net = build_pose_net(name, height=192, width=640, depth_channels=channels)
                counts[f"{name} (depth_channels={channels})"] = _count(net)
        mlf = build_pose_net("mlf", height=192, width=640, depth_channels=3)
    for label, count in counts.items():
        print(f"pose net {label:32s} {count:>12,d} parameters")
    # The authors' count: every conv and linear shared, private BNs, 6-channel depth input.
    assert _count(mlf) == 42_919_048
    # mlf = rgb net + a second set of BNs (4,800 channels × γ, β) + the 2 stream weights
    assert counts["mlf (depth_channels=1)"] == counts["rgb (depth_channels=1)"] + 2 * 4800 + 2
    # late = rgb net + depth net + alpha
    assert counts["late (depth_channels=3)"] == 2 * counts["rgb (depth_channels=1)"] + 2


def test_output_scale_and_rotation_are_exposed():
    net = build_pose_net("rgb", height=H, width=W, rotation="euler", output_scale=0.001).eval()
    ref = build_pose_net("rgb", height=H, width=W).eval()
    ref.load_state_dict(net.state_dict())
    frames = _frames()
    with torch.no_grad():
        torch.testing.assert_close(net(*frames) * 10, ref(*frames))
    assert net.rotation == "euler" and ref.rotation == "axisangle"


def test_rgb_normalisation_option_changes_the_input():
    net = build_pose_net("rgb", height=H, width=W, normalize_rgb=False).eval()
    rgb_t, rgb_s, *_ = _frames()
    pair = net.rgb_pair(rgb_t, rgb_s)
    torch.testing.assert_close(pair, torch.cat([rgb_t, rgb_s], 1))
    net.normalize_rgb = True
    torch.testing.assert_close(net.rgb_pair(rgb_t, rgb_s), (torch.cat([rgb_t, rgb_s], 1) - 0.45) / 0.225)


def test_per_pair_normalisation_gives_a_darkened_pair_the_same_pose():
    net = _calibrate(build_pose_net("rgb", height=H, width=W, normalize_rgb="per_pair", antisymmetric=True),
                     lambda n, step: n(*_frames(seed=step)[:2])).eval()
    rgb_t, rgb_s, *_ = _frames()
    pair = net.rgb_pair(rgb_t, rgb_s)
    # each sample's pair: zero mean and unit std over both frames (shared, so the frames keep their
    # relative brightness)
    torch.testing.assert_close(pair.mean(dim=(1, 2, 3)), torch.zeros(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(pair.std(dim=(1, 2, 3)), torch.ones(2), atol=1e-5, rtol=0)
    brighter = net.rgb_pair(rgb_t, 1.5 * rgb_t)  # per-frame statistics would make the two frames equal
    assert (brighter[:, 3:].mean(dim=(1, 2, 3)) > brighter[:, :3].mean(dim=(1, 2, 3)) + 0.3).all()
    dark = 0.04  # the synthetic set's low-light sections: 2.5-7 % of the light
    with torch.no_grad():
        lit, dimmed = net(rgb_t, rgb_s), net(dark * rgb_t, dark * rgb_s)
        torch.testing.assert_close(dimmed, lit, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(net(rgb_s, rgb_t), -lit, atol=1e-6, rtol=1e-5)
        fixed = build_pose_net("rgb", height=H, width=W, antisymmetric=True).eval()
        fixed.load_state_dict(net.state_dict())
        # the fixed (x - 0.45) / 0.225 does not: its pose changes with the light
        change = (fixed(dark * rgb_t, dark * rgb_s) - fixed(rgb_t, rgb_s)).norm()
        assert change > 0.1 * fixed(rgb_t, rgb_s).norm()


def test_per_image_normalisation_gives_a_darkened_image_the_same_depth():
    net = _calibrate(DepthNet(normalize_input="per_image"), lambda n, step: n(_frames(seed=step)[0]))
    image = _frames()[0]
    dark = 0.04  # the synthetic set's low-light sections: 2.5-7 % of the light
    with torch.no_grad():
        lit, dimmed = net(image).disp, net(dark * image).disp
        for a, b in zip(lit, dimmed):
            torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-4)
        fixed = DepthNet().eval()
        fixed.load_state_dict(net.state_dict())
        # Monodepth2's fixed (x - 0.45) / 0.225 does not: its depth changes with the light
        assert (fixed(dark * image).disp[0] - fixed(image).disp[0]).abs().mean() > 1e-3
    with pytest.raises(ValueError, match=r"normalize_input must be one of \('fixed', 'per_image'\), got 'imagenet'"):
        DepthNet(normalize_input="imagenet")
    with pytest.raises(ValueError, match="normalize_rgb must be one of .*got 'per_image'"):
        build_pose_net("rgb", height=H, width=W, normalize_rgb="per_image")


@pytest.mark.parametrize("channels", [1, 3])
def test_depth_pair_replicates_each_frame(channels):
    net = build_pose_net("depth", height=H, width=W, depth_channels=channels)
    _, _, d_t, d_s = _frames()
    pair = net.depth_pair(d_t, d_s)
    assert pair.shape == (2, 2 * channels, H, W)
    torch.testing.assert_close(pair[:, :channels], d_t.expand(-1, channels, -1, -1))
    torch.testing.assert_close(pair[:, channels:], d_s.expand(-1, channels, -1, -1))


def test_late_fusion_mixes_the_two_streams_by_softmax_alpha():
    net = build_pose_net("late", height=H, width=W).eval()
    frames = _frames()
    with torch.no_grad():
        net.alpha.copy_(torch.tensor([20.0, -20.0]))  # all weight on the RGB stream
        only_rgb = net(*frames)
        rgb_alone = net.rgb_regressor(net.rgb_encoder(net.rgb_pair(*frames[:2]))[-1].flatten(1)) * 0.01
        torch.testing.assert_close(only_rgb, rgb_alone)
        net.alpha.zero_()
        depth_alone = (
            net.depth_regressor(net.depth_encoder(net.depth_pair(*frames[2:]))[-1].flatten(1)) * 0.01
        )
        torch.testing.assert_close(net(*frames), 0.5 * (rgb_alone + depth_alone))


def test_temporal_order_swaps_the_pair_and_inverts_the_prediction():
    net = build_pose_net("early", height=H, width=W, rotation="euler", temporal_order=True).eval()
    rgb_t, rgb_s, d_t, d_s = _frames()
    with torch.no_grad():
        forward = net(rgb_t, rgb_s, d_t, d_s)
        backward = net(rgb_s, rgb_t, d_s, d_t)  # raw prediction for the pair [source, target]
        swapped = net(rgb_t, rgb_s, d_t, d_s, source_is_previous=True)
        mixed = net(rgb_t, rgb_s, d_t, d_s, source_is_previous=torch.tensor([True, False]))
    expected = invert_transform(pose_vec_to_mat(backward, "euler"))
    torch.testing.assert_close(pose_vec_to_mat(swapped, "euler"), expected, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(mixed[0], swapped[0])
    torch.testing.assert_close(mixed[1], forward[1])
    plain = build_pose_net("early", height=H, width=W, rotation="euler").eval()
    plain.load_state_dict(net.state_dict())
    with torch.no_grad():  # without temporal_order the flag changes nothing
        torch.testing.assert_close(plain(rgb_t, rgb_s, d_t, d_s, source_is_previous=True), forward)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_antisymmetric_pose_negates_when_the_frames_swap(name, mode):
    net = build_pose_net(name, height=H, width=W, antisymmetric=True)
    plain = build_pose_net(name, height=H, width=W)
    plain.load_state_dict(net.state_dict())
    net.train(mode == "train")
    plain.train(mode == "train")
    rgb_t, rgb_s, d_t, d_s = _frames()
    with torch.no_grad():
        ab, ba = net(rgb_t, rgb_s, d_t, d_s), net(rgb_s, rgb_t, d_s, d_t)
        torch.testing.assert_close(ba, -ab, atol=1e-8, rtol=1e-4)
        assert ab.abs().max() > 1e-6  # a real, non-zero prediction
        if mode == "eval":  # the antisymmetric part of the plain net's two orders
            expected = (plain(rgb_t, rgb_s, d_t, d_s) - plain(rgb_s, rgb_t, d_s, d_t)) / 2
            torch.testing.assert_close(ab, expected, atol=1e-8, rtol=1e-4)
        same = net(rgb_t, rgb_t, d_t, d_t)  # identical frames: no motion, exactly
    assert same.abs().max() < 1e-9


def test_antisymmetric_pose_cannot_output_a_constant():
    """The degenerate solution (one constant rotation for every pair) is out of reach: a regressor
    whose output ignores the input gives zero."""
    net = build_pose_net("mlf", height=H, width=W, antisymmetric=True).eval()
    with torch.no_grad():
        net.regressor.fc3.weight.zero_()
        net.regressor.fc3.bias.fill_(1.0)
        plain_out = build_pose_net("mlf", height=H, width=W).eval()
        plain_out.load_state_dict(net.state_dict())
        frames = _frames()
        assert torch.allclose(plain_out(*frames), torch.full((2, 6), 0.01))
        assert net(*frames).abs().max() == 0


# ------------------------------------------------------------------------------ channel exchange
def test_channel_exchange_swaps_exactly_the_channels_below_threshold():
    bn = StreamBatchNorm2d(8, 2)
    exchange = ChannelExchange(bn, ExchangeSpec(threshold=0.02, mode="paper"))
    scales = torch.ones(2, 8)
    scales[0, [1, 3]] = torch.tensor([0.01, -0.015])  # in RGB's half: swapped
    scales[0, 6] = 0.001  # outside RGB's exchangeable half: kept in "paper" mode
    scales[1, [4, 7]] = 0.019  # in depth's half: swapped
    scales[1, 0] = 0.0  # outside depth's half: kept
    scales[1, 5] = 0.02  # exactly at the threshold: kept
    x = torch.randn(6, 8, 2, 3)  # streams of batch 3 stacked
    out = exchange(x, scales)
    rgb, depth = x[:3], x[3:]
    for c in range(8):
        torch.testing.assert_close(out[:3, c], depth[:, c] if c in (1, 3) else rgb[:, c])
        torch.testing.assert_close(out[3:, c], rgb[:, c] if c in (4, 7) else depth[:, c])
    released = ChannelExchange(bn, ExchangeSpec(threshold=0.02, mode="release"))(x, scales)
    torch.testing.assert_close(released[:3, 6], depth[:, 6])  # the release swaps any channel
    torch.testing.assert_close(released[3:, 0], rgb[:, 0])
    assert ChannelExchange(bn, ExchangeSpec(mode="all")).exchangeable == (slice(0, 8), slice(0, 8))


@pytest.mark.parametrize("mode", ["train", "eval"])
def test_channel_exchange_inside_the_trunk(mode):
    torch.manual_seed(0)
    trunk = ResNetTrunk((3, 3), num_streams=2, exchange=ExchangeSpec(0.02, "paper"))
    block = trunk.layer2[1]
    with torch.no_grad():
        block.bn2[0].weight[[0, 5, 100]] = 0.01  # channel 100 is in depth's half: RGB keeps it
        block.bn2[1].weight[[70, 127]] = -0.005
    seen = {}
    block.bn2.register_forward_hook(lambda m, i, o: seen.update(bn=o.clone()))
    block.exchange.register_forward_hook(lambda m, i, o: seen.update(ex=o.clone()))
    trunk.train(mode == "train")
    x = torch.rand(4, 6, H, W)
    with torch.set_grad_enabled(mode == "train"):
        trunk(x)
    bn, ex = seen["bn"], seen["ex"]
    rgb_swapped = torch.zeros(128, dtype=torch.bool)
    rgb_swapped[[0, 5]] = True
    depth_swapped = torch.zeros(128, dtype=torch.bool)
    depth_swapped[[70, 127]] = True
    torch.testing.assert_close(ex[:2, rgb_swapped], bn[2:, rgb_swapped])
    torch.testing.assert_close(ex[:2, ~rgb_swapped], bn[:2, ~rgb_swapped])
    torch.testing.assert_close(ex[2:, depth_swapped], bn[:2, depth_swapped])
    torch.testing.assert_close(ex[2:, ~depth_swapped], bn[2:, ~depth_swapped])


def test_stream_batch_norm_inference_path_matches_per_stream_batch_norm():
    bn = StreamBatchNorm2d(16, 2).eval()
    with torch.no_grad():
        for k, b in enumerate(bn):
            b.weight.uniform_(0.5, 1.5)
            b.bias.normal_()
            b.running_mean.normal_()
            b.running_var.uniform_(0.5, 2.0 + k)
    x = torch.randn(6, 16, 5, 7).contiguous(memory_format=torch.channels_last)
    expected = torch.cat([bn[0](x[:3]), bn[1](x[3:])]).detach()
    with torch.inference_mode():
        out = bn(x)
    torch.testing.assert_close(out, expected)
    assert out.is_contiguous(memory_format=torch.channels_last)


def test_mlf_exchangeable_scales_and_fractions():
    net = build_pose_net("mlf", height=H, width=W)
    scales = net.exchangeable_bn_scales()
    blocks = net.encoder.exchange_modules()
    assert len(blocks) == 8 and len(scales) == 16
    widths = [bn[0].num_features for _, _, bn in blocks]
    assert [s.numel() for s in scales] == [w // 2 for w in widths for _ in range(2)]
    first_bn = blocks[0][2]
    with torch.no_grad():
        first_bn[0].weight[:8] = 0.0  # 8 of layer1.0's 64 RGB channels
        first_bn[1].weight[32:36] = 0.0  # 4 of its depth channels
    fractions = net.exchange_fractions()
    assert fractions["layer1.0.bn2/rgb"] == pytest.approx(8 / 64)
    assert fractions["layer1.0.bn2/depth"] == pytest.approx(4 / 64)
    assert sum(fractions.values()) == pytest.approx(12 / 64)
    # the regulariser's γ are views: their gradient reaches the BN weights of both streams
    sum(s.abs().sum() for s in net.exchangeable_bn_scales()).backward()
    assert (
        float(first_bn[0].weight.grad[:32].abs().sum()) > 0
        and float(first_bn[0].weight.grad[32:].abs().sum()) == 0
    )
    assert (
        float(first_bn[1].weight.grad[32:].abs().sum()) > 0
        and float(first_bn[1].weight.grad[:32].abs().sum()) == 0
    )
    for name in ("rgb", "early", "late", "middle"):
        assert build_pose_net(name, height=H, width=W).exchangeable_bn_scales() == []


# ------------------------------------------------------------------------- ImageNet (torchvision)
def _torchvision_state(with_counters: bool = True) -> dict[str, torch.Tensor]:
    """A torchvision resnet18 state dict: keys/shapes of the Monodepth2 encoder listing, random values."""
    g = torch.Generator().manual_seed(1)
    state = {}
    for line in ENCODER_TSV.read_text().splitlines()[1:]:
        key, shape = line.split("\t")
        key = key.removeprefix("encoder.")
        dims = [int(d) for d in shape.strip("[]").split(",") if d.strip()]
        if key.endswith("num_batches_tracked"):
            if with_counters:
                state[key] = torch.tensor(7)
        elif key.endswith("running_var"):
            state[key] = torch.rand(dims, generator=g) + 0.5
        else:
            state[key] = torch.randn(dims, generator=g)
    return state


def test_torchvision_layout_loads_into_the_trunk(tmp_path):
    state = _torchvision_state()
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    trunk = ResNetTrunk((3,), pretrained=path)
    own = trunk.state_dict()
    assert set(own) == set(state) - {"fc.weight", "fc.bias"}  # our names are torchvision's
    for key, value in own.items():
        torch.testing.assert_close(value, state[key])
    # RGB pair: first conv replicated and divided by the number of frames (Monodepth2)
    pair = ResNetTrunk((3, 3), pretrained=path)
    torch.testing.assert_close(pair.conv1.weight, torch.cat([state["conv1.weight"]] * 2, 1) / 2)
    # disparity pair: one channel per frame gets the RGB filters' sum
    disp = ResNetTrunk((1, 1), pretrained=path)
    torch.testing.assert_close(
        disp.conv1.weight, state["conv1.weight"].sum(1, keepdim=True).repeat(1, 2, 1, 1) / 2
    )
    # two streams with private BNs: the ImageNet BN goes into both
    two = ResNetTrunk((3, 3), num_streams=2, pretrained=path)
    for k in (0, 1):
        torch.testing.assert_close(
            two.layer3[0].downsample[1][k].running_var, state["layer3.0.downsample.1.running_var"]
        )
        torch.testing.assert_close(two.bn1[k].weight, state["bn1.weight"])
    # pose nets and the depth net take the same path
    mlf = build_pose_net("mlf", height=H, width=W, pretrained=str(path))
    torch.testing.assert_close(mlf.encoder.layer4[1].conv2.weight, state["layer4.1.conv2.weight"])
    torch.testing.assert_close(
        DepthNet(pretrained=path).encoder.layer1[0].bn1.bias, state["layer1.0.bn1.bias"]
    )


def test_torchvision_file_without_counters_loads(tmp_path):
    path = tmp_path / "old.pth"
    torch.save(_torchvision_state(with_counters=False), path)
    trunk = ResNetTrunk((3,), pretrained=path)
    assert int(trunk.bn1.num_batches_tracked) == 0


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda s: s.update({"layer5.0.conv1.weight": torch.zeros(1)}),
            "unexpected key 'layer5.0.conv1.weight'",
        ),
        (lambda s: s.pop("layer2.0.downsample.0.weight"), "missing key 'layer2.0.downsample.0.weight'"),
        (lambda s: s.update({"layer1.0.bn1.weight": torch.zeros(3)}), "layer1.0.bn1.weight.*shape"),
    ],
)
def test_torchvision_file_errors_name_the_key_and_file(tmp_path, edit, message):
    state = _torchvision_state()
    edit(state)
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    with pytest.raises(ValueError, match=message) as info:
        ResNetTrunk((3,), pretrained=path)
    assert "bad.pth" in str(info.value)
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        ResNetTrunk((3,), pretrained=tmp_path / "missing.pth")


# ----------------------------------------------------------------------------------- gradients
@pytest.mark.parametrize("name", NAMES)
def test_gradients_reach_every_parameter(name):
    torch.manual_seed(0)
    net = build_pose_net(name, height=32, width=96).train()
    net(*_frames(height=32, width=96)).pow(2).sum().backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing
    dead = [n for n, p in net.named_parameters() if float(p.grad.abs().sum()) == 0]
    assert not dead, f"zero gradient for {dead[:5]}"


def test_depth_net_gradients_flow():
    net = DepthNet().train()
    rgb, *_ = _frames(height=64, width=96)
    sum(d.mean() for d in net(rgb).disp).backward()
    assert all(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in net.parameters())


# ------------------------------------------------------------------------------------ precision
# bf16 keeps 8 bits of mantissa (~0.2-0.4 % per rounding). A ResNet at random initialisation is chaotic:
# rounding only its INPUT image (or only its conv weights) to bf16 already moves the fp32 pose by 2-4 %
# (measured here), so that is no test of the bf16 path. The comparison uses nets whose residual branches
# are damped (bn2 γ = 0.2, calibrated batch-norm statistics), closer to trained ResNets. Measured over 3
# seeds × 6 nets: 1.1-3.8 % on the pose vector (relative L2 over the batch; the disparity-input net is
# the worst), < 0.5 % on the disparities. A wrong bf16 path (layout, BN folding) is off by far more.
BF16_POSE_TOL, BF16_DISP_TOL = 0.05, 0.02


def _damp_residual_branches(net: nn.Module, gamma: float = 0.2) -> None:
    with torch.no_grad():
        for module in net.modules():
            if hasattr(module, "bn2"):
                for bn in module.bn2.modules():
                    if isinstance(bn, nn.BatchNorm2d):
                        bn.weight.fill_(gamma)


def _relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm())


@pytest.mark.parametrize("name", NAMES)
def test_bf16_matches_fp32(name):
    torch.manual_seed(0)
    net = build_pose_net(name, height=H, width=W)
    _damp_residual_branches(net)
    _calibrate(net, lambda n, step: n(*_frames(seed=10 + step)))
    frames = _frames(seed=3)
    with torch.inference_mode():
        reference = net(*frames)
        set_precision(net, "fp32")  # channels-last fp32: other oneDNN kernels, the same numbers
        torch.testing.assert_close(net(*frames), reference, rtol=1e-4, atol=1e-7)
        set_precision(net, "bf16")
        assert module_precision(net) == "bf16"
        low = net(*frames)
    assert low.dtype == torch.float32
    assert _relative(low, reference) <= BF16_POSE_TOL


def test_depth_net_bf16_matches_fp32():
    torch.manual_seed(0)
    net = DepthNet()
    _damp_residual_branches(net)
    _calibrate(net, lambda n, step: n(_frames(seed=10 + step)[0]))
    rgb = _frames(seed=3)[0]
    with torch.inference_mode():
        reference = net(rgb).disp  # NCHW weights
        set_precision(net, "fp32")  # channels-last
        for a, b in zip(net(rgb).disp, reference):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
        set_precision(net, "bf16")
        low = net(rgb).disp
    assert net.encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    for a, b in zip(low, reference):
        assert a.dtype == torch.float32
        assert _relative(a, b) <= BF16_DISP_TOL


def test_set_precision_rejects_unknown_precision():
    with pytest.raises(ValueError, match="fp32.*bf16"):
        set_precision(DepthNet(), "fp16")


# ------------------------------------------------------------------------------------ bad input
def test_resolution_not_divisible_by_32_is_rejected():
    with pytest.raises(ValueError, match="height must be a positive multiple of 32, got 100"):
        build_pose_net("mlf", height=100, width=W)
    with pytest.raises(ValueError, match="divisible by 32, got 60x192"):
        DepthNet()(torch.rand(1, 3, 60, 192))


def test_wrong_channel_count_and_size_are_rejected():
    net = build_pose_net("early", height=H, width=W)
    rgb_t, rgb_s, d_t, d_s = _frames()
    with pytest.raises(ValueError, match=r"rgb_source must have shape \(B, 3, 64, 192\)"):
        net(rgb_t, torch.rand(2, 4, H, W), d_t, d_s)
    with pytest.raises(ValueError, match=r"disp_target must have shape \(B, 1, 64, 192\)"):
        net(rgb_t, rgb_s, d_t.repeat(1, 3, 1, 1), d_s)
    with pytest.raises(ValueError, match="built for 64x192"):
        net(*_frames(height=128))
    with pytest.raises(ValueError, match="needs disp_source"):
        net(rgb_t, rgb_s, d_t, None)
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        DepthNet()(torch.rand(1, 1, H, W))
    # a net that ignores a modality accepts None for it
    assert build_pose_net("rgb", height=H, width=W).eval()(rgb_t, rgb_s, None, None).shape == (2, 6)


def test_unknown_names_and_options_are_rejected():
    with pytest.raises(ValueError, match="unknown pose net 'cross'.*rgb, depth, early, late, middle, mlf"):
        build_pose_net("cross", height=H, width=W)
    with pytest.raises(ValueError, match="unknown option 'treshold'.*threshold"):
        build_pose_net("mlf", height=H, width=W, treshold=0.1)
    with pytest.raises(ValueError, match="rotation must be one of"):
        build_pose_net("rgb", height=H, width=W, rotation="quaternion")
    with pytest.raises(ValueError, match="depth_channels must be one of"):
        build_pose_net("depth", height=H, width=W, depth_channels=2)
    with pytest.raises(ValueError, match="fusion.pose_net.exchange='half': expected one of paper"):
        build_pose_net("mlf", height=H, width=W, exchange="half")


# ------------------------------------------------------------------------------ frozen copies
def _exchange_some_channels(net: nn.Module) -> None:
    with torch.no_grad():
        for scales in net.exchangeable_bn_scales():
            scales[::4] = 0.0


@pytest.mark.parametrize("name", NAMES)
def test_frozen_copy_gives_the_plain_nets_output(name):
    torch.manual_seed(0)
    net = build_pose_net(name, height=H, width=W, **({"exchange": "release"} if name == "mlf" else {}))
    _damp_residual_branches(net)
    _exchange_some_channels(net)
    _calibrate(net, lambda n, step: n(*_frames(seed=10 + step)))
    frames = _frames(seed=4)
    for precision, tol in (("fp32", 1e-5), ("bf16", BF16_POSE_TOL)):
        set_precision(net, precision)
        frozen = freeze(net)
        with torch.inference_mode():
            plain, fast = net(*frames), frozen(*frames)
        assert fast.dtype == torch.float32
        assert _relative(fast, plain) <= tol, precision
    assert not any(isinstance(m, nn.BatchNorm2d) for m in frozen.modules())  # all folded
    assert not frozen.training and not any(p.requires_grad for p in frozen.parameters())
    # the original is untouched: still trainable, its batch norms in place
    assert all(p.requires_grad for p in net.parameters())
    assert any(isinstance(m, nn.BatchNorm2d) for m in net.modules())


def test_frozen_depth_net_and_two_stream_trunk_match_the_plain_ones():
    torch.manual_seed(0)
    depth_net = _calibrate(DepthNet(), lambda n, step: n(_frames(seed=20 + step)[0]))
    trunk = ResNetTrunk((3, 3), num_streams=2, exchange=ExchangeSpec(0.02, "paper"))
    _calibrate(trunk, lambda n, step: n(torch.rand(4, 6, H, W)))
    with torch.no_grad():
        trunk.layer2[0].bn2[0].weight[:10] = 0.0  # exchanged channels of stream 0
    image, x = _frames(seed=5)[0], torch.rand(4, 6, H, W)
    with torch.inference_mode():
        for a, b in zip(freeze(depth_net)(image).disp, depth_net(image).disp):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
        frozen = freeze(trunk)
        features, plain = frozen(x), trunk(x)
        assert len(features) == 5
        for a, b in zip(features, plain):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(frozen.encode(list(x.chunk(2))), plain[-1], rtol=1e-4, atol=1e-4)


def test_frozen_copy_keeps_the_weights_it_was_made_from():
    """A copy: later changes to the net (an optimiser step) do not reach it, nor does it share storage."""
    torch.manual_seed(0)
    net = _calibrate(DepthNet(), lambda n, step: n(_frames(seed=20 + step)[0]))
    image = _frames(seed=5)[0]
    frozen = freeze(net)
    with torch.no_grad():
        before = frozen(image).disp[0]
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
        torch.testing.assert_close(frozen(image).disp[0], before, rtol=0, atol=0)
        torch.testing.assert_close(freeze(net)(image).disp[0], net(image).disp[0], rtol=1e-4, atol=1e-6)


_REFAULT_SCRIPT = """
import resource, sys, torch
from fusionvo.models import tune_cpu_allocator
if sys.argv[1] == "tuned":
    assert tune_cpu_allocator(max_cached_bytes=(1 << 31) - 1, heap_only=True)
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
def step():  # a 96 MB tensor, as big as the loss tensors of a 192x640 training step, used and freed
    torch.ones(24 << 20).sum()
step()
before = faults()
for _ in range(3):
    step()
print(faults() - before)
"""


@pytest.mark.parametrize("mode", ["default", "tuned"])
def test_heap_only_allocator_stops_refaulting_big_buffers(mode: str) -> None:
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _REFAULT_SCRIPT, mode], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    faults = int(done.stdout.split()[-1])
    pages = 3 * (96 << 20) // 4096  # what three fresh 96 MB buffers touch
    if mode == "default":  # glibc mmaps and unmaps every such buffer: each use faults its pages in again
        assert faults > pages // 2, faults
    else:
        assert faults < pages // 20, faults
