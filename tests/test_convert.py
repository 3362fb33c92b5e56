"""The converter for the authors' released weights, and portable checkpoints.

The release's state dicts are rebuilt from the key/shape listings in tests/data/reference_checkpoints (random
values; the fc1 input size scaled to the test resolution). A small functional forward written from the
release's documented behaviour (not from our modules) checks that the converted nets compute the same.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from conftest import DATA
from fusionvo.checkpoint import build_checkpoint_meta, load_model_checkpoint, save_model_checkpoint
from fusionvo.convert import (
    MLFVO_VARIANTS,
    apply_plan,
    convert_mlfvo,
    main,
    mlfvo_pose_kwargs,
    mlfvo_pose_plan,
    monodepth2_depth_plan,
)
from fusionvo.models import DepthNet, build_pose_net

REFERENCE = DATA / "reference_checkpoints"
POSE_TSV = {v: REFERENCE / f"mlfvo_pose_{v}.tsv" for v in MLFVO_VARIANTS}
H, W = 64, 192
FULL_FC_IN = 512 * 6 * 20


def _listing(path: Path) -> dict[str, tuple[int, ...]]:
    rows = {}
    for line in path.read_text().splitlines()[1:]:
        key, shape = line.split("\t")
        rows[key] = tuple(int(d) for d in shape.strip("[]").split(",") if d.strip())
    return rows


def _random_state(listing: dict[str, tuple[int, ...]], seed: int, height: int = H, width: int = W):
    """Random tensors for a key listing; fc1 inputs resized to ``height``×``width``; some bn2 γ tiny."""
    g = torch.Generator().manual_seed(seed)
    fc_in = 512 * (height // 32) * (width // 32)
    state = {}
    for key, shape in listing.items():
        shape = tuple(fc_in if d == FULL_FC_IN else d for d in shape)
        if key.endswith("num_batches_tracked"):
            state[key] = torch.tensor(1000 + len(state))
        elif key.endswith("running_var"):
            state[key] = torch.rand(shape, generator=g) + 0.5
        elif key.endswith("running_mean") or key.endswith(".bias"):
            state[key] = 0.1 * torch.randn(shape, generator=g)
        elif re.search(r"bn\d?(\.bn_\d)?\.weight$|downsample\.1(\.bn_\d)?\.weight$", key):
            gamma = torch.rand(shape, generator=g) * 0.5 + 0.25
            if ".bn2." in key:  # some channels below the exchange threshold, in both halves
                gamma[torch.rand(shape, generator=g) < 0.15] = 0.01
            state[key] = gamma
        elif len(shape) > 1:  # conv / linear weights, He-scaled
            fan_in = int(torch.tensor(shape[1:]).prod())
            state[key] = torch.randn(shape, generator=g) * (2.0 / fan_in) ** 0.5
        else:
            state[key] = torch.randn(shape, generator=g)
    return state


def _write_release(directory: Path, variant: str, seed: int = 0) -> dict[str, dict]:
    directory.mkdir(parents=True, exist_ok=True)
    files = {
        "encoder.pth": {
            **_random_state(_listing(REFERENCE / "monodepth2_encoder.tsv"), seed),
            "height": H,
            "width": W,
        },
        "depth.pth": _random_state(_listing(REFERENCE / "monodepth2_depth_decoder.tsv"), seed + 1),
        "pose.pth": _random_state(_listing(POSE_TSV[variant]), seed + 2),
    }
    for name, state in files.items():
        torch.save(state, directory / name)
    return files


# --------------------------------------------------------------------------- layouts (no tensors)
@pytest.mark.parametrize("variant", list(MLFVO_VARIANTS))
def test_plan_covers_the_release_listing_at_192x640(variant):
    listing = _listing(POSE_TSV[variant])
    name = MLFVO_VARIANTS[variant][0]
    with torch.device("meta"):
        net = build_pose_net(name, **mlfvo_pose_kwargs(variant, 192, 640))
    plan = mlfvo_pose_plan(variant, net)
    used = [key for keys in plan.values() for key in keys]
    assert sorted(used) == sorted(listing), "every release key consumed exactly once"
    for ours, value in net.state_dict().items():
        parts = [listing[key] for key in plan[ours]]
        combined = (sum(p[0] for p in parts), *parts[0][1:]) if len(parts) > 1 else parts[0]
        assert combined == tuple(value.shape), ours


def test_depth_plan_covers_the_monodepth2_listing():
    encoder = _listing(REFERENCE / "monodepth2_encoder.tsv")
    decoder = _listing(REFERENCE / "monodepth2_depth_decoder.tsv")
    with torch.device("meta"):
        net = DepthNet()
    plan = monodepth2_depth_plan(net)
    used = {key for keys in plan.values() for key in keys}
    assert used == (set(encoder) - {"encoder.fc.weight", "encoder.fc.bias"}) | set(decoder)
    source = {**encoder, **decoder}
    for ours, value in net.state_dict().items():
        assert source[plan[ours][0]] == tuple(value.shape), ours


def _bn(x, state, prefix):
    return F.batch_norm(
        x, state[f"{prefix}.running_mean"], state[f"{prefix}.running_var"],
        state[f"{prefix}.weight"], state[f"{prefix}.bias"], training=False, eps=1e-5,
    )  # fmt: skip


def _reference_encoder(streams, state, conv_key, bn_key, exchange_threshold=None):
    """ResNet-18 over per-stream inputs, written from the release's description (CE after every bn2)."""
    xs = [F.conv2d(x, state[conv_key("conv1", k)], stride=2, padding=3) for k, x in enumerate(streams)]
    xs = [F.max_pool2d(F.relu(_bn(x, state, bn_key("bn1", k))), 3, 2, 1) for k, x in enumerate(xs)]
    for layer in range(1, 5):
        for block in range(2):
            p = f"layer{layer}.{block}"
            stride = 2 if layer > 1 and block == 0 else 1
            out = [
                F.conv2d(x, state[conv_key(f"{p}.conv1", k)], stride=stride, padding=1)
                for k, x in enumerate(xs)
            ]
            out = [F.relu(_bn(o, state, bn_key(f"{p}.bn1", k))) for k, o in enumerate(out)]
            out = [F.conv2d(o, state[conv_key(f"{p}.conv2", k)], padding=1) for k, o in enumerate(out)]
            out = [_bn(o, state, bn_key(f"{p}.bn2", k)) for k, o in enumerate(out)]
            if exchange_threshold is not None:  # every channel with |γ| below the threshold is swapped
                low = [state[bn_key(f"{p}.bn2", k) + ".weight"].abs() < exchange_threshold for k in range(2)]
                out = [
                    torch.where(low[0][None, :, None, None], out[1], out[0]),
                    torch.where(low[1][None, :, None, None], out[0], out[1]),
                ]
            if layer > 1 and block == 0:
                xs = [
                    _bn(
                        F.conv2d(x, state[conv_key(f"{p}.downsample.0", k)], stride=2),
                        state,
                        bn_key(f"{p}.downsample.1", k),
                    )
                    for k, x in enumerate(xs)
                ]
            xs = [F.relu(o + x) for o, x in zip(out, xs)]
    return [x.flatten(1) for x in xs]


def _linear(x, state, prefix):
    return F.linear(x, state[f"{prefix}.weight"], state[f"{prefix}.bias"])


def _reference_head(x, state, fc):
    x = F.relu(_linear(x, state, fc("fc1")))
    x = F.relu(_linear(x, state, fc("fc2")))
    return _linear(x, state, fc("fc3_t")), _linear(x, state, fc("fc3_r"))


def _reference_pose(variant, state, rgb_pair, disp_pair):
    """The release's pose output ``(t, r)`` for the pair ``[I_prev, I_cur]``, before inversion."""
    scale = MLFVO_VARIANTS[variant][1]

    def parallel_conv(name, k):
        kind = "conv7x7" if name == "conv1" else "conv1x1" if name.endswith("downsample.0") else "conv3x3"
        return f"{name}.{kind}_{k}.weight"

    if variant == "multi_layer":
        feats = _reference_encoder(
            [rgb_pair, disp_pair], state, lambda n, k: f"{n}.module.weight", lambda n, k: f"{n}.bn_{k}", 0.02
        )
        heads = [_reference_head(f, state, lambda n: f"{n}.module") for f in feats]
    elif variant == "early":
        (feat,) = _reference_encoder(
            [torch.cat([rgb_pair, disp_pair], 1)], state, lambda n, k: f"{n}.weight", lambda n, k: n
        )
        t, r = _reference_head(feat, state, lambda n: n)
        return scale * t, scale * r
    else:
        feats = _reference_encoder([rgb_pair, disp_pair], state, parallel_conv, lambda n, k: f"{n}.bn_{k}")
        if variant == "middle":
            joint = torch.cat([F.relu(_linear(f, state, f"fc1.linear_{k}")) for k, f in enumerate(feats)], 1)
            x = joint * torch.sigmoid(_linear(joint, state, "soft_fusion"))
            x = F.relu(_linear(F.relu(_linear(x, state, "fc2_1")), state, "fc2_2"))
            return scale * _linear(x, state, "fc3_t"), scale * _linear(x, state, "fc3_r")
        heads = [_reference_head(f, state, lambda n, k=k: f"{n}.linear_{k}") for k, f in enumerate(feats)]
    w = torch.softmax(state["alpha"], 0)
    return tuple(scale * (w[0] * heads[0][i] + w[1] * heads[1][i]) for i in range(2))


# ------------------------------------------------------------------------------ the conversion
@pytest.mark.parametrize("variant", list(MLFVO_VARIANTS))
def test_conversion_fills_every_tensor_and_computes_what_the_release_computes(tmp_path, variant):
    files = _write_release(tmp_path / "release", variant, seed=5)
    if variant == "multi_layer":  # through the CLI and a saved checkpoint (the others in memory, faster)
        out = tmp_path / "model.ckpt"
        main(["from=mlfvo", f"src={tmp_path / 'release'}", f"out={out}", f"variant={variant}"])
        depth_net, pose_net, meta = load_model_checkpoint(out)
    else:
        depth_net, pose_net, meta = convert_mlfvo(tmp_path / "release", variant)
    name, scale = MLFVO_VARIANTS[variant]
    assert meta["pose_net"]["name"] == name and meta["image_size"] == [H, W]
    assert meta["source"] == {"format": "mlfvo", "variant": variant}
    assert (pose_net.rotation, pose_net.output_scale, pose_net.depth_channels) == ("euler", scale, 3)
    assert not pose_net.normalize_rgb and pose_net.temporal_order
    # every tensor of ours equals its source tensor(s)
    pose_source, plan = files["pose.pth"], mlfvo_pose_plan(variant, pose_net)
    for key, value in pose_net.state_dict().items():
        expected = (
            torch.cat([pose_source[k] for k in plan[key]])
            if len(plan[key]) > 1
            else pose_source[plan[key][0]]
        )
        assert torch.equal(value, expected), key
    depth_source = {**files["encoder.pth"], **files["depth.pth"]}
    depth_plan = monodepth2_depth_plan(depth_net)
    for key, value in depth_net.state_dict().items():
        assert torch.equal(value, depth_source[depth_plan[key][0]]), key
    # and the converted pose net computes the release's output for the pair [I_prev, I_cur]
    g = torch.Generator().manual_seed(0)
    prev, cur = torch.rand(2, 1, 3, H, W, generator=g)
    with torch.no_grad():
        disp_prev, disp_cur = depth_net(prev).disp[0], depth_net(cur).disp[0]
        pose = pose_net(prev, cur, disp_prev, disp_cur)  # target = I_prev, source = I_cur
        t, r = _reference_pose(
            variant, pose_source, torch.cat([prev, cur], 1),
            torch.cat([disp_prev.repeat(1, 3, 1, 1), disp_cur.repeat(1, 3, 1, 1)], 1),
        )  # fmt: skip
        exchanged = pose_net.exchange_fractions()
    torch.testing.assert_close(pose, torch.cat([t, r], 1), rtol=1e-4, atol=1e-8)
    if variant == "multi_layer":
        assert 0.05 < sum(exchanged.values()) / len(exchanged) < 0.3  # the exchange path really ran


def test_depth_conversion_matches_a_functional_monodepth2():
    enc = _random_state(_listing(REFERENCE / "monodepth2_encoder.tsv"), 2)
    dec = _random_state(_listing(REFERENCE / "monodepth2_depth_decoder.tsv"), 3)
    depth_net = DepthNet().eval()
    plan = monodepth2_depth_plan(depth_net)
    depth_net.load_state_dict(
        apply_plan(plan, {**enc, **dec}, "test", ignored=("encoder.fc.weight", "encoder.fc.bias"))
    )
    image = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(1))
    trunk_state = {k[8:]: v for k, v in enc.items() if k.startswith("encoder.")}
    (feat0,) = _reference_encoder([(image - 0.45) / 0.225], trunk_state,
                                  lambda n, k: f"{n}.weight", lambda n, k: n)  # fmt: skip
    with torch.no_grad():
        ours = depth_net(image)
        feats = depth_net.encoder((image - 0.45) / 0.225)
    torch.testing.assert_close(feats[-1].flatten(1), feat0, rtol=1e-4, atol=1e-6)

    def conv(x, i, inner=".conv"):
        return F.conv2d(
            F.pad(x, (1, 1, 1, 1), mode="reflect"),
            dec[f"decoder.{i}{inner}.conv.weight"],
            dec[f"decoder.{i}{inner}.conv.bias"],
        )

    x, disps = feats[-1], {}
    for level in range(4, -1, -1):
        i = 2 * (4 - level)
        x = F.interpolate(F.elu(conv(x, i)), scale_factor=2, mode="nearest")
        if level > 0:
            x = torch.cat([x, feats[level - 1]], 1)
        x = F.elu(conv(x, i + 1))
        if level < 4:
            disps[level] = torch.sigmoid(conv(x, 10 + level, inner=""))
    for s in range(4):
        torch.testing.assert_close(ours.disp[s], disps[s], rtol=1e-4, atol=1e-6)


# ------------------------------------------------------------------------------- wrong files
def test_wrong_release_files_name_the_first_offending_key(tmp_path):
    _write_release(tmp_path, "early")
    with pytest.raises(ValueError, match=r"pose.pth: missing key 'conv1.module.weight'.*another variant"):
        convert_mlfvo(tmp_path, "multi_layer")  # the early net's file given as multi-layer
    pose = torch.load(tmp_path / "pose.pth")
    pose["fc4.weight"] = torch.zeros(1)
    torch.save(pose, tmp_path / "pose.pth")
    with pytest.raises(ValueError, match=r"pose.pth: unexpected key 'fc4.weight'"):
        convert_mlfvo(tmp_path, "early")
    encoder = torch.load(tmp_path / "encoder.pth")
    del encoder["height"]
    torch.save(encoder, tmp_path / "encoder.pth")
    with pytest.raises(ValueError, match=r"encoder.pth: missing int entry 'height'"):
        convert_mlfvo(tmp_path, "early")
    (tmp_path / "depth.pth").unlink()
    with pytest.raises(FileNotFoundError, match="depth.pth"):
        convert_mlfvo(tmp_path, "early")
    with pytest.raises(ValueError, match="unknown MLF-VO variant 'cen'.*multi_layer"):
        convert_mlfvo(tmp_path, "cen")


@pytest.mark.parametrize(
    "args,message",
    [
        (["from=mlfvo", "out=x.ckpt", "src=SRC"], "error: missing variant"),
        (["from=monodepth2", "src=SRC", "out=x.ckpt", "variant=early"], "error: unknown source format from='monodepth2'"),
        (["from=mlfvo", "src=SRC", "out=x.ckpt", "varient=early"], "error: unknown option 'varient'"),
        (["from=mlfvo", "src=SRC", "out=x.ckpt", "variant=early"], "error: MLF-VO release file not found: SRC/encoder.pth"),
    ],
)
def test_cli_bad_arguments_are_one_line_and_exit_code_2(tmp_path, capsys, args, message):
    args = [a.replace("SRC", str(tmp_path)) for a in args]
    with pytest.raises(SystemExit) as exited:
        main(args)
    assert exited.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message.replace("SRC", str(tmp_path))), lines


def test_monodepth2s_non_tensor_encoder_entries_are_accepted_and_checked(tmp_path):
    _write_release(tmp_path, "early", seed=1)
    encoder = torch.load(tmp_path / "encoder.pth")
    torch.save({**encoder, "use_stereo": False}, tmp_path / "encoder.pth")  # as Monodepth2's trainer saves it
    _, _, meta = convert_mlfvo(tmp_path, "early")
    assert meta["image_size"] == [H, W]
    torch.save({**encoder, "use_stereo": "no"}, tmp_path / "encoder.pth")
    with pytest.raises(ValueError, match=r"encoder.pth: entry 'use_stereo' is a str, expected bool"):
        convert_mlfvo(tmp_path, "early")


# -------------------------------------------------------------------------------- checkpoints
def _small_nets():
    torch.manual_seed(0)
    kwargs = {"height": H, "width": W, "rotation": "euler", "threshold": 0.05}
    return DepthNet().eval(), build_pose_net("mlf", **kwargs).eval(), kwargs


def test_checkpoint_round_trip_and_lightning_layout(tmp_path):
    depth_net, pose_net, kwargs = _small_nets()
    meta = build_checkpoint_meta("mlf", {**kwargs, "pretrained": "/somewhere/resnet18.pth"}, {}, (H, W))
    assert meta["pose_net"] == {"name": "mlf", **kwargs} and meta["image_size"] == [H, W]
    assert (meta["min_depth"], meta["max_depth"]) == (0.1, 100.0)
    path = save_model_checkpoint(tmp_path / "plain.ckpt", depth_net, pose_net, meta)
    depth2, pose2, meta2 = load_model_checkpoint(path)
    assert meta2 == meta and pose2.rotation == "euler" and not pose2.training
    for a, b in ((depth_net, depth2), (pose_net, pose2)):
        for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
            assert ka == kb and torch.equal(va, vb)
    # a Lightning checkpoint: same prefixes plus other modules and trainer state
    plain = torch.load(path)
    lightning = {
        "state_dict": {**plain["state_dict"], "loss.ssim.kernel": torch.ones(3)},
        "fusionvo": meta, "epoch": 3, "global_step": 12, "optimizer_states": [],
        "pytorch-lightning_version": "2.6.0",
    }  # fmt: skip
    torch.save(lightning, tmp_path / "last.ckpt")
    _, pose3, _ = load_model_checkpoint(tmp_path / "last.ckpt")
    frames = (torch.rand(1, 3, H, W), torch.rand(1, 3, H, W), torch.rand(1, 1, H, W), torch.rand(1, 1, H, W))
    with torch.no_grad():
        torch.testing.assert_close(pose3(*frames), pose_net(*frames), rtol=0, atol=0)


def test_checkpoint_errors(tmp_path):
    depth_net, pose_net, kwargs = _small_nets()
    torch.save({"state_dict": {}}, tmp_path / "no_meta.ckpt")
    with pytest.raises(ValueError, match="no_meta.ckpt: not a fusionvo checkpoint.*'fusionvo'"):
        load_model_checkpoint(tmp_path / "no_meta.ckpt")
    meta = build_checkpoint_meta("mlf", kwargs, {}, (H, W))
    path = save_model_checkpoint(tmp_path / "ok.ckpt", depth_net, pose_net, meta)
    checkpoint = torch.load(path)
    del checkpoint["state_dict"]["pose_net.alpha"]
    torch.save(checkpoint, tmp_path / "missing.ckpt")
    with pytest.raises(ValueError, match=r"missing.ckpt \(pose_net\): missing key 'alpha'"):
        load_model_checkpoint(tmp_path / "missing.ckpt")
    checkpoint = torch.load(path)
    checkpoint["fusionvo"]["pose_net"] = {"name": "early", "height": H, "width": W}  # weights of another net
    torch.save(checkpoint, tmp_path / "other.ckpt")
    with pytest.raises(ValueError, match=r"other.ckpt \(pose_net\): missing key 'encoder.bn1.weight'"):
        load_model_checkpoint(tmp_path / "other.ckpt")
    with pytest.raises(FileNotFoundError):
        load_model_checkpoint(tmp_path / "absent.ckpt")
    with pytest.raises(ValueError, match="disagrees with image_size"):
        build_checkpoint_meta("mlf", kwargs, {}, (H, 2 * W))
    with pytest.raises(ValueError, match="has no option 'embed_dim'"):
        build_checkpoint_meta("mlf", {**kwargs, "embed_dim": 3}, {}, (H, W))
