"""What the fusion study measures: channel exchange counted and decided in fp32, its own learning rate,
the shared depth start (``model.depth_init``), the ground-truth depth oracle, the study rows."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch

from conftest import TINY_SIZE, compose_train, tiny_train_overrides
from fusionvo.builders import build_system
from fusionvo.checkpoint import EMA_KEY, load_pose_init
from fusionvo.config_checks import ConfigError, validate_config
from fusionvo.geometry import depth_to_disp, disp_to_depth
from fusionvo.models import build_pose_net, exchange_summary, set_precision
from fusionvo.train import train


def _mlf(**kwargs):
    return build_pose_net("mlf", height=TINY_SIZE[0], width=TINY_SIZE[1], **kwargs)


def _set_gammas(net, value: float, count: int) -> None:
    """The first ``count`` exchangeable channels of each CE layer and stream get ``|γ| = value``."""
    with torch.no_grad():
        for _, exchange, bn in net.encoder.exchange_modules():
            for stream, span in enumerate(exchange.exchangeable):
                bn[stream].weight[span.start:span.start + count] = value


# ------------------------------------------------------------------------------ exchange accounting


def test_exchange_counts_report_the_exact_fraction_of_hand_set_gammas() -> None:
    net = _mlf(exchange="paper", threshold=0.02)
    _set_gammas(net, 0.01, count=8)
    counts = net.exchange_counts()
    assert len(counts) == 16  # 8 residual blocks x 2 streams
    for count in counts:
        assert count.exchanged == 8 and count.exchangeable == count.channels // 2
    summary = exchange_summary(counts)
    widths = [64, 64, 64, 64, 128, 128, 128, 128, 256, 256, 256, 256, 512, 512, 512, 512]
    assert summary["mean_exchangeable"] == pytest.approx(np.mean([8 / (w // 2) for w in widths]), abs=1e-12)
    assert summary["mean_of_all"] == pytest.approx(np.mean([8 / w for w in widths]), abs=1e-12)
    assert summary["exchanged"] == 8 * 16
    assert summary["layers"]["layer1.0.bn2/rgb"] == {"exchanged": 8, "exchangeable": 32, "channels": 64,
                                                      "fraction": 0.25}
    # the logged fractions (of all channels) agree
    assert net.exchange_fractions()["layer4.1.bn2/depth"] == pytest.approx(8 / 512)
    # a net without exchange records none
    assert exchange_summary(_mlf(exchange="none").exchange_counts()) is None


def test_the_exchange_decision_is_made_in_fp32_at_the_threshold() -> None:
    net = _mlf(exchange="all", threshold=0.02)
    _set_gammas(net, 0.01998, count=3)  # rounds to 0.020020 in bf16: above the threshold there
    name, exchange, bn = net.encoder.exchange_modules()[0]
    scales = bn.scales()
    assert bool((scales.bfloat16().abs() < torch.tensor(0.02).bfloat16())[0, :3].any()) is False  # the bf16 trap
    assert exchange.exchange_mask(scales)[:, :3].all()
    fp32 = sum(c.exchanged for c in net.exchange_counts())
    assert fp32 == 3 * 16
    set_precision(net, "bf16")
    assert net.encoder.conv1.weight.dtype == torch.bfloat16 and bn[0].weight.dtype == torch.float32
    assert sum(c.exchanged for c in net.exchange_counts()) == fp32
    # and the bf16 net's forward does swap those channels: stream 0 gets stream 1's channel 0
    block = net.encoder.layer1[0]
    x = torch.randn(4, 64, 8, 8).bfloat16()
    with torch.no_grad():
        out = block.exchange(x, block.bn2.scales())
    torch.testing.assert_close(out[:2, :3], x[2:, :3], rtol=0, atol=0)
    torch.testing.assert_close(out[:2, 3:], x[:2, 3:], rtol=0, atol=0)


def test_the_exchange_gammas_get_their_own_learning_rate(tiny_dataset: Path, tmp_path: Path) -> None:
    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=mlf", "model.pose_lr_scale=3", "model.optimizer.lr=1e-4",
                 "model.exchange_lr_scale=50"]
    system = build_system(compose_train(overrides, run_dir=tmp_path))
    optimizer = system.configure_optimizers()["optimizer"]
    lrs = [group["lr"] for group in optimizer.param_groups]
    assert lrs == pytest.approx([1e-4, 3e-4, 5e-3])
    gammas = {id(p) for p in optimizer.param_groups[2]["params"]}
    assert gammas == {id(p) for p in system.pose_net.exchange_bn_weights()} and len(gammas) == 16  # 8 blocks x 2 streams
    grouped = [id(p) for group in optimizer.param_groups for p in group["params"]]
    assert sorted(grouped) == sorted(id(p) for p in system.parameters())  # each parameter once
    # without the option the paper's single pose group is kept
    plain = build_system(compose_train([*tiny_train_overrides(tiny_dataset), "fusion=mlf"], run_dir=tmp_path))
    assert len(plain.configure_optimizers()["optimizer"].param_groups) == 1


def test_an_mlf_run_records_its_exchange_and_gamma_histograms(tiny_dataset: Path, tmp_path: Path) -> None:
    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=1), "fusion=mlf", "callbacks.last_checkpoint=null",
                 "callbacks.image_panels=null"]
    train(compose_train(overrides, run_dir=tmp_path))
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    exchange = metrics["exchange"]
    assert set(exchange) >= {"mean_exchangeable", "mean_of_all", "layers"} and len(exchange["layers"]) == 16
    assert exchange["mean_exchangeable"] == 0.0  # one step from γ = 1
    assert (tmp_path / "plots" / "gamma_histograms.png").stat().st_size > 0
    assert metrics["depth_source"] == "predicted" and metrics["depth_init"] is None
    assert metrics["variant"] == "mlf"
    # the checkpoint holds plain Python values only: the safe loader (what the test stage uses) reads it
    checkpoint = torch.load(metrics["checkpoint"], map_location="cpu", weights_only=True)
    assert isinstance(checkpoint["fusionvo"], dict) and isinstance(checkpoint["hyper_parameters"]["force_nan_steps"], list)


def test_the_report_shows_the_exchanged_share(tmp_path: Path) -> None:
    from fusionvo.report import build_table, collect_runs, to_markdown

    block = {"09": {"ate_rmse": 1.0, "t_rel": 2.0, "r_rel": 3.0, "rpe_trans": 0.1, "rpe_rot": 0.2}}
    block["average"] = dict(block["09"])
    for job, (variant, exchanged, abs_rel) in enumerate([("mlf", 0.125, 0.2), ("rgb", None, 0.3)]):
        folder = tmp_path / str(job)
        folder.mkdir()
        payload = {"fusion": variant, "variant": variant, "seed": 0, "status": "ok", "test": block,
                   "test_depth": {"abs_rel": abs_rel},
                   "depth_init": "/machine/checkout/data/depth_start/fp01/depth_start_866966fc4a53.ckpt",
                   "exchange": None if exchanged is None else {"mean_exchangeable": exchanged}}
        (folder / "metrics.json").write_text(json.dumps(payload))
    table = build_table(collect_runs(tmp_path))
    mlf = next(row for row in table.rows if row.fusion == "mlf")
    assert mlf.cells["run_exchanged"].mean == pytest.approx(12.5)
    assert mlf.cells["run_abs_rel"].mean == pytest.approx(0.2)
    rgb = next(row for row in table.rows if row.fusion == "rgb")
    assert "run_exchanged" not in rgb.cells
    markdown = to_markdown(table)
    assert "exchanged %" in markdown.splitlines()[0] and "| 12.50 |" in markdown
    # the start is named by what names it on any machine: cache fingerprint and weights digest
    from fusionvo.report.render import write_report

    report = write_report(table, tmp_path / "report")["markdown"].read_text()
    assert "Depth start (model.depth_init): .../depth_start/fp01/depth_start_866966fc4a53.ckpt.\n" in report


# ---------------------------------------------------------------------------------- depth start


def _one_step_checkpoint(tiny_dataset: Path, run_dir: Path, fusion: str = "rgb") -> Path:
    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=1), f"fusion={fusion}", "test=false",
                 "callbacks.last_checkpoint=null", "callbacks.image_panels=null"]
    record = train(compose_train(overrides, run_dir=run_dir))
    return Path(record.checkpoint)


def test_depth_init_starts_the_depth_net_from_the_checkpoint(tiny_dataset: Path, tmp_path: Path) -> None:
    ckpt = _one_step_checkpoint(tiny_dataset, tmp_path / "pretrain")
    saved = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=mlf", f"model.depth_init={ckpt}"]
    system = build_system(compose_train(overrides, run_dir=tmp_path / "run"))
    fresh = build_system(compose_train([*tiny_train_overrides(tiny_dataset), "fusion=mlf"], run_dir=tmp_path / "x"))
    differs = 0
    for key, value in system.depth_net.state_dict().items():
        torch.testing.assert_close(value, saved[f"depth_net.{key}"], rtol=0, atol=0)
        differs += not torch.equal(value, fresh.depth_net.state_dict()[key])
    assert differs > 0  # it is not the fresh initialisation


def test_a_mismatched_depth_init_is_one_error_naming_the_key(tiny_dataset: Path, tmp_path: Path) -> None:
    ckpt = _one_step_checkpoint(tiny_dataset, tmp_path / "pretrain")
    checkpoint = torch.load(ckpt, map_location="cpu", weights_only=False)
    checkpoint["state_dict"]["depth_net.decoder.extra.weight"] = torch.zeros(1)
    bad = tmp_path / "bad.ckpt"
    torch.save(checkpoint, bad)
    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=mlf", f"model.depth_init={bad}"]
    with pytest.raises(ValueError, match=r"unexpected key 'decoder\.extra\.weight'"):
        build_system(compose_train(overrides, run_dir=tmp_path / "run"))
    missing = compose_train([*tiny_train_overrides(tiny_dataset), f"model.depth_init={tmp_path / 'none.ckpt'}"],
                            run_dir=tmp_path / "run")
    with pytest.raises(ConfigError, match="model.depth_init=.*no such checkpoint file"):
        validate_config(missing)


def test_a_start_trained_in_another_depth_range_or_input_is_one_error_naming_both(tiny_dataset: Path, tmp_path: Path) -> None:
    """A start's sigmoid disparity means a depth only within the range it was trained in (and its
    translations are in those units): loading it into a run of another ``model.min_depth`` is refused. So is
    a depth start into a run whose depth net normalises its input otherwise: its weights would see images
    of another range."""
    ckpt = _one_step_checkpoint(tiny_dataset, tmp_path / "pretrain")  # model.min_depth 0.1, fixed input
    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=mlf", f"model.depth_init={ckpt}",
                 "model.depth_net.normalize_input=per_image"]
    with pytest.raises(ValueError, match=r"model\.depth_init=.*trained with normalize_input='fixed'; this run has "
                                         r"model\.depth_net\.normalize_input='per_image'"):
        build_system(compose_train(overrides, run_dir=tmp_path / "input"))
    for key in ("depth_init", "pose_init"):
        overrides = [*tiny_train_overrides(tiny_dataset), "fusion=mlf", f"model.{key}={ckpt}", "model.min_depth=0.01"]
        with pytest.raises(ValueError, match=rf"model\.{key}=.*trained with min_depth=0\.1, max_depth=100\.0; "
                                             r"this run has model\.min_depth=0\.01, model\.max_depth=100\.0"):
            build_system(compose_train(overrides, run_dir=tmp_path / key))
    # the same range loads; a bare state dict, which records none, loads too
    build_system(compose_train([*tiny_train_overrides(tiny_dataset), "fusion=mlf", f"model.depth_init={ckpt}",
                                f"model.pose_init={ckpt}"], run_dir=tmp_path / "same"))
    bare = tmp_path / "bare.ckpt"
    torch.save({"state_dict": torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]}, bare)
    build_system(compose_train([*tiny_train_overrides(tiny_dataset), "fusion=mlf", f"model.depth_init={bare}",
                                "model.min_depth=0.01"], run_dir=tmp_path / "bare"))


def test_the_start_fingerprint_is_the_identity_of_what_the_start_learns(tmp_path: Path) -> None:
    """The shared start's cache key: the learning sections of the pretraining config's identity and the
    data's identity; where the checkout lies and how fast the data loads leave it as it is."""
    from fusionvo.study import (
        FINGERPRINT_SECTIONS,
        compose_pretrain_config,
        depth_start_fingerprint,
        start_identity,
    )

    cfg = compose_pretrain_config([], tmp_path / "a")
    fingerprint = depth_start_fingerprint(cfg)
    learned = start_identity(cfg)
    assert set(learned) == {*FINGERPRINT_SECTIONS, "data_identity"} and "root" not in learned["data"]
    assert depth_start_fingerprint(compose_pretrain_config([], tmp_path / "b")) == fingerprint
    assert depth_start_fingerprint(compose_pretrain_config(["data.num_workers=2", "logger=tensorboard",
                                                            "callbacks.image_panels=null"], tmp_path / "a")) == fingerprint
    for learns in ("model.depth_net.normalize_input=per_image", f"model.pose_init={tmp_path / 'start.ckpt'}",
                   "data.synthetic.seed=1", "trainer.max_steps=5"):
        assert depth_start_fingerprint(compose_pretrain_config([learns], tmp_path / "a")) != fingerprint, learns


def _rgb_pose_checkpoint(path: Path, name: str = "rgb") -> dict[str, torch.Tensor]:
    """A checkpoint file holding a trained-looking RGB pose net (random weights and BN statistics)."""
    torch.manual_seed(3)
    source = _net("rgb")
    with torch.no_grad():
        for key, value in source.state_dict().items():
            if value.is_floating_point():
                value.copy_(torch.rand_like(value) * 0.5 + 0.1 if "running_var" in key else torch.randn_like(value) * 0.05)
    state = {f"pose_net.{k}": v.clone() for k, v in source.state_dict().items()}
    torch.save({"state_dict": state, "fusionvo": {"pose_net": {"name": name}}}, path)
    return source.eval()


def _net(name: str):
    return build_pose_net(name, height=TINY_SIZE[0], width=TINY_SIZE[1], antisymmetric=True)


def test_pose_init_starts_every_variant_from_the_rgb_pose_net(tmp_path: Path) -> None:
    """rgb starts as the checkpoint's net, early fusion computes it whatever the depth (zero depth filters),
    the depth trunks read each disparity as grey, mlf's shared convs and both streams' BN are the start's."""
    source = _rgb_pose_checkpoint(tmp_path / "start.ckpt")
    conv1 = source.encoder.conv1.weight
    rgb = [torch.rand(2, 3, *TINY_SIZE) for _ in range(2)]
    disp = [torch.rand(2, 1, *TINY_SIZE) for _ in range(2)]
    expected = source(rgb[0], rgb[1], None, None)
    started = {}
    nets = {}
    for name in ("rgb", "depth", "early", "late", "middle", "mlf"):
        nets[name] = _net(name)
        started[name] = load_pose_init(nets[name], tmp_path / "start.ckpt")
        nets[name].eval()
    assert started == {"rgb": ["encoder", "regressor"], "depth": ["encoder", "regressor"],
                       "early": ["encoder", "regressor"],
                       "late": ["rgb_encoder", "depth_encoder", "rgb_regressor", "depth_regressor"],
                       "middle": ["rgb_encoder", "depth_encoder"], "mlf": ["encoder", "regressor"]}
    torch.testing.assert_close(nets["rgb"](rgb[0], rgb[1], None, None), expected, rtol=0, atol=0)
    torch.testing.assert_close(nets["early"](rgb[0], rgb[1], disp[0], disp[1]), expected, rtol=1e-5, atol=1e-6)
    early_conv1 = nets["early"].encoder.conv1.weight
    assert torch.equal(early_conv1[:, :6], conv1) and not early_conv1[:, 6:].any()
    summed = torch.cat([conv1[:, :3].sum(1, keepdim=True), conv1[:, 3:].sum(1, keepdim=True)], dim=1)
    for trunk in (nets["depth"].encoder, nets["late"].depth_encoder, nets["middle"].depth_encoder):
        torch.testing.assert_close(trunk.conv1.weight, summed, rtol=0, atol=0)
        assert torch.equal(trunk.layer3[1].conv2.weight, source.encoder.layer3[1].conv2.weight)
    assert torch.equal(nets["middle"].rgb_encoder.layer4[0].conv1.weight, source.encoder.layer4[0].conv1.weight)
    mlf = nets["mlf"].encoder
    assert torch.equal(mlf.conv1.weight, conv1)
    for stream in range(2):
        assert torch.equal(mlf.layer2[0].bn2[stream].weight, source.encoder.layer2[0].bn2.weight)
        assert torch.equal(mlf.bn1[stream].running_var, source.encoder.bn1.running_var)
    assert torch.equal(nets["mlf"].regressor.fc3.weight, source.regressor.fc3.weight)


def test_pose_init_from_another_pose_net_or_no_file_is_one_error(tiny_dataset: Path, tmp_path: Path) -> None:
    _rgb_pose_checkpoint(tmp_path / "mlf.ckpt", name="mlf")
    with pytest.raises(ValueError, match=r"model.pose_init=.*mlf\.ckpt.*its pose net is 'mlf'; a pose start must be"):
        load_pose_init(_net("late"), tmp_path / "mlf.ckpt")
    torch.save({"state_dict": {"depth_net.x": torch.zeros(1)}}, tmp_path / "depth_only.ckpt")
    with pytest.raises(ValueError, match=r"holds no 'pose_net\.encoder\.\*' weights"):
        load_pose_init(_net("rgb"), tmp_path / "depth_only.ckpt")
    missing = compose_train([*tiny_train_overrides(tiny_dataset), f"model.pose_init={tmp_path / 'none.ckpt'}"],
                            run_dir=tmp_path / "run")
    with pytest.raises(ConfigError, match="model.pose_init=.*no such checkpoint file"):
        validate_config(missing)


def test_pose_init_through_the_config_starts_the_pose_net(tiny_dataset: Path, tmp_path: Path) -> None:
    ckpt = _one_step_checkpoint(tiny_dataset, tmp_path / "pretrain")
    checkpoint = torch.load(ckpt, map_location="cpu", weights_only=False)
    saved = {**checkpoint["state_dict"], **(checkpoint.get(EMA_KEY) or {}).get("average", {})}
    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=early", f"model.depth_init={ckpt}",
                 f"model.pose_init={ckpt}"]
    system = build_system(compose_train(overrides, run_dir=tmp_path / "run"))
    for key, value in system.pose_net.encoder.state_dict().items():
        if key != "conv1.weight":
            torch.testing.assert_close(value, saved[f"pose_net.encoder.{key}"], rtol=0, atol=0)
    assert torch.equal(system.pose_net.encoder.conv1.weight[:, :6], saved["pose_net.encoder.conv1.weight"])


# --------------------------------------------------------------------------- ground-truth depth


def test_depth_to_disp_inverts_disp_to_depth() -> None:
    disp = torch.linspace(0.0, 1.0, 11)
    depth = disp_to_depth(disp, 0.1, 100.0)[1]
    torch.testing.assert_close(depth_to_disp(depth, 0.1, 100.0), disp, rtol=1e-5, atol=1e-6)
    assert depth_to_disp(torch.tensor([0.0, 1e6]), 0.1, 100.0).tolist() == [0.0, 0.0]  # invalid, beyond max


def _median(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Per image ``(B,)``: the median of ``x (B, 1, H, W)`` over ``valid``."""
    return torch.where(valid, x, torch.nan).flatten(-3).nanmedian(dim=-1).values


def test_the_oracle_is_the_true_depth_at_the_depth_nets_scale() -> None:
    from fusionvo.inference import oracle_disparity

    truth = torch.tensor([[1.0, 2.0], [4.0, 0.0]]).reshape(1, 1, 2, 2)  # metres; one invalid pixel
    predicted = depth_to_disp(torch.full((1, 1, 2, 2), 0.05), 0.01, 100.0)  # a fresh net's flat 5 cm
    oracle = disp_to_depth(oracle_disparity(truth, predicted, 0.01, 100.0), 0.01, 100.0)[1]
    # median of the valid truth is 2 m, of the prediction there 0.05: the truth x 0.025, the invalid pixel at max_depth
    torch.testing.assert_close(oracle, torch.tensor([[0.025, 0.05], [0.1, 100.0]]).reshape(1, 1, 2, 2), rtol=1e-5, atol=0)
    # an image with no valid pixel stays all invalid, and the image beside it keeps its own scale
    both = oracle_disparity(torch.cat([truth, torch.zeros_like(truth)]), predicted.repeat(2, 1, 1, 1), 0.01, 100.0)
    assert both[1].eq(0).all() and torch.equal(both[:1], oracle_disparity(truth, predicted, 0.01, 100.0))


def test_ground_truth_depth_source_feeds_the_true_depth_at_the_predicted_scale(tiny_dataset: Path, tmp_path: Path) -> None:
    from hydra.utils import instantiate

    from fusionvo.data.datamodule import finish_train_batch

    overrides = [*tiny_train_overrides(tiny_dataset), "fusion=early", "fusion.depth_source=ground_truth",
                 "data.train_depth=true"]
    cfg = compose_train(overrides, run_dir=tmp_path)
    validate_config(cfg)
    datamodule = instantiate(cfg.data)
    datamodule.setup("fit")
    batch = finish_train_batch(next(iter(datamodule.train_dataloader())))
    assert batch["depth_gt"].shape == (2, 3, 1, *TINY_SIZE) and bool((batch["depth_gt"] > 0).any())
    system = build_system(cfg)
    depth_range = (system.hparams.min_depth, system.hparams.max_depth)
    seen = {}

    def capture(module, args, kwargs):
        seen["disp_target"], seen["disp_source"] = args[2], args[3]

    def check(fed: torch.Tensor, truth: torch.Tensor, predicted_disp: torch.Tensor) -> None:
        """``fed``: what the pose net got for frames of true depth ``truth`` and predicted ``predicted_disp``."""
        fed_depth = disp_to_depth(fed, *depth_range)[1]
        predicted = disp_to_depth(predicted_disp, *depth_range)[1]
        valid = truth > 0  # the sky has no depth: it is fed as max_depth
        assert valid.float().mean() > 0.5 and bool(fed[~valid].eq(0).all())
        # the truth times one factor per image that gives it the depth net's median, in the net's range
        factor = (_median(predicted, valid) / _median(truth, valid))[:, None, None, None]
        expected = (truth * factor).clamp(*depth_range)
        torch.testing.assert_close(fed_depth[valid], expected[valid], rtol=1e-4, atol=0)
        torch.testing.assert_close(_median(fed_depth, valid), _median(predicted, valid), rtol=1e-4, atol=0)
        assert bool((factor < 0.1).all())  # a fresh net's depth is ~2 x min_depth: far from metres

    system.pose_net.register_forward_pre_hook(capture, with_kwargs=True)
    disp = system.predict_disparities(batch["frames_aug"])[0].detach()
    system.snippet_poses(batch, disp)
    check(seen["disp_target"], batch["depth_gt"][:, 1].repeat(2, 1, 1, 1), disp[:, 1].repeat(2, 1, 1, 1))
    check(seen["disp_source"], torch.cat([batch["depth_gt"][:, 0], batch["depth_gt"][:, 2]]),
          torch.cat([disp[:, 0], disp[:, 2]]))
    # evaluation pairs use the truth of frames t and t+1, at the scale of their own disparities
    pairs = next(iter(datamodule.val_dataloader()))
    with torch.no_grad():
        pair_disp = system.eval()._eval_step(pairs, None, None)
    check(seen["disp_target"], pairs["depth_gt"], pair_disp[:, 0])
    check(seen["disp_source"], pairs["depth_gt_next"], pair_disp[:, 1])


def test_detach_pose_disp_keeps_the_pose_nets_gradient_out_of_the_depth_net(tiny_dataset: Path, tmp_path: Path) -> None:
    from hydra.utils import instantiate

    from fusionvo.data.datamodule import finish_train_batch

    cfg = compose_train([*tiny_train_overrides(tiny_dataset), "fusion=depth", "model.detach_pose_disp=false"],
                        run_dir=tmp_path)
    datamodule = instantiate(cfg.data)
    datamodule.setup("fit")
    batch = finish_train_batch(next(iter(datamodule.train_dataloader())))
    system = build_system(cfg)

    def gradients(detach: bool) -> tuple[float, float]:
        """|grad| summed over the depth net and the pose net of a loss on the translations alone."""
        system.hparams.detach_pose_disp = detach
        system.zero_grad(set_to_none=True)
        poses = system.snippet_poses(batch, system.predict_disparities(batch["frames_aug"])[0])
        torch.stack(poses)[..., :3, 3].sum().backward()
        return tuple(sum(float(p.grad.abs().sum()) for p in net.parameters() if p.grad is not None)
                     for net in (system.depth_net, system.pose_net))

    attached, detached = gradients(False), gradients(True)
    # attached, the pose net pulls on the depth net through its input; detached, the depth net learns from
    # the photometric loss only
    assert attached[0] > 0 and detached[0] == 0
    assert attached[1] > 0 and detached[1] > 0


def test_ground_truth_depth_source_without_depth_is_a_clear_error(tiny_dataset: Path, tmp_path: Path) -> None:
    from fusionvo.data.kitti import FrameReader, SnippetDataset, load_sequence

    cfg = compose_train([*tiny_train_overrides(tiny_dataset), "fusion.depth_source=ground_truth"], run_dir=tmp_path)
    with pytest.raises(ConfigError, match="fusion.depth_source=ground_truth .* set data.train_depth=true"):
        validate_config(cfg)
    sequence = load_sequence(tiny_dataset, "00")
    no_depth = FrameReader(dataclasses.replace(sequence, depth_paths=None), TINY_SIZE)
    with pytest.raises(ValueError, match="needs ground-truth depth, but these sequences have no depth/ folder"):
        SnippetDataset([no_depth], with_depth=True)


# -------------------------------------------------------------------------------- data and rows


def test_frame_stride_spaces_the_snippet(tiny_dataset: Path) -> None:
    from fusionvo.data.kitti import FrameReader, SnippetDataset, load_sequence

    reader = FrameReader(load_sequence(tiny_dataset, "00"), TINY_SIZE)
    one, two = SnippetDataset([reader]), SnippetDataset([reader], stride=2)
    assert len(one) == 6 and len(two) == 4  # 8 frames: t in 1..6 and 2..5
    item = two[0]
    assert item["index"] == 2
    for k, frame in enumerate((0, 2, 4)):
        expected = torch.from_numpy(reader.image(frame)).permute(2, 0, 1).float() / 255
        torch.testing.assert_close(item["frames"][k], expected)
    with pytest.raises(ValueError, match="data.frame_stride=0"):
        SnippetDataset([reader], stride=0)


@pytest.mark.parametrize(
    "variant,fusion,exchange,source",
    [("mlf_exchange_none", "mlf", "none", "predicted"), ("mlf_gt_depth", "mlf", "paper", "ground_truth"),
     ("early_gt_depth", "early", None, "ground_truth"), ("late", "late", None, "predicted")],
)
def test_study_rows_compose(variant: str, fusion: str, exchange: str | None, source: str) -> None:
    cfg = compose_train([f"variant={variant}", "experiment=synthetic_quick"])
    assert cfg.fusion.name == fusion and cfg.fusion.depth_source == source
    assert cfg.fusion.pose_net.get("exchange") == exchange
    assert cfg.data.train_depth == (source == "ground_truth")
    assert cfg.fusion.pose_net.antisymmetric  # the experiment's settings still apply
    assert cfg.variant_name == variant.replace("_exchange_none", " exchange=none").replace("_gt_depth", " gt-depth")


def test_the_depth_start_is_cached_and_remade_when_its_config_changes(tmp_path: Path) -> None:
    from fusionvo.study import ensure_depth_start

    calls = []

    def fake_train(overrides, run_dir):  # stands for fusionvo.train: a checkpoint and a metrics.json
        calls.append(list(overrides))
        run_dir.mkdir(parents=True)
        torch.save({"state_dict": {"depth_net.w": torch.full((1,), float(len(calls)))}}, run_dir / "best.ckpt")
        return {"status": "ok", "checkpoint": str(run_dir / "best.ckpt"), "test_depth": {"abs_rel": 0.18}}

    cache = tmp_path / "cache"
    first, record = ensure_depth_start(["trainer.max_steps=3"], cache_root=cache, root_dir=tmp_path, train=fake_train)
    assert not record["reused"] and record["test_depth"] == {"abs_rel": 0.18} and first.is_file()
    again, record = ensure_depth_start(["trainer.max_steps=3"], cache_root=cache, root_dir=tmp_path, train=fake_train)
    assert again == first and record["reused"] and len(calls) == 1  # nothing retrained
    assert json.loads((first.parent / "depth_start.json").read_text())["fingerprint"] == first.parent.name
    assert not [p.name for p in first.parent.iterdir() if p.name.startswith(".")]  # no temporary file left
    # a changed pretraining config or changed data make a new start; where the data lies does not
    other, record = ensure_depth_start(["trainer.max_steps=4"], cache_root=cache, root_dir=tmp_path, train=fake_train)
    assert other != first and not record["reused"] and len(calls) == 2
    data, _ = ensure_depth_start(["trainer.max_steps=3", "data.synthetic.seed=1"], cache_root=cache,
                                 root_dir=tmp_path, train=fake_train)
    assert data not in (first, other) and len(calls) == 3
    moved, record = ensure_depth_start(["trainer.max_steps=3"], cache_root=cache, root_dir=tmp_path / "elsewhere",
                                       train=fake_train)
    assert moved == first and record["reused"]
    assert torch.load(first, weights_only=True)["state_dict"]["depth_net.w"].item() == 1.0
    # every job is handed a path that names the depth weights: a start retrained elsewhere with other
    # weights (same config, other rounding) gets another path, hence another job config hash
    assert first.name == f"depth_start_{record['depth_weights_sha256'][:12]}.ckpt"
    (first.parent / "depth_start.ckpt").unlink()
    first.unlink()
    torch.save({"state_dict": {"depth_net.w": torch.full((1,), 7.0)}}, first.parent / "depth_start.ckpt")
    retrained, record = ensure_depth_start(["trainer.max_steps=3"], cache_root=cache, root_dir=tmp_path,
                                           train=fake_train)
    assert retrained.parent == first.parent and retrained != first and record["reused"]


def test_an_interrupted_depth_start_goes_on_from_its_last_checkpoint(tmp_path: Path) -> None:
    from fusionvo.study import ensure_depth_start, run_pretrain

    seen = []

    def fake_train(overrides, run_dir):  # what it finds of the earlier attempt, then a finished run
        seen.append(sorted(p.name for p in run_dir.rglob("*")) if run_dir.exists() else None)
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        torch.save({"state_dict": {"depth_net.w": torch.ones(1)}}, run_dir / "best.ckpt")
        return {"status": "ok", "checkpoint": str(run_dir / "best.ckpt"), "resumed_from_step": 300}

    cache = tmp_path / "cache"
    ensure_depth_start(["trainer.max_steps=3"], cache_root=cache, root_dir=tmp_path, train=fake_train)
    (folder,) = cache.iterdir()
    (folder / "depth_start.json").unlink()  # as if killed before the record: the run is kept to go on from
    (folder / "run" / "checkpoints" / "last.ckpt").write_bytes(b"")
    _, record = ensure_depth_start(["trainer.max_steps=3"], cache_root=cache, root_dir=tmp_path, train=fake_train)
    assert "last.ckpt" in seen[-1] and record["resumed_from_step"] == 300 and not record["reused"]
    (folder / "depth_start.json").unlink()
    (folder / "run" / "checkpoints" / "last.ckpt").unlink()  # nothing to go on from: started again
    ensure_depth_start(["trainer.max_steps=3"], cache_root=cache, root_dir=tmp_path, train=fake_train)
    assert seen[-1] is None
    commands = []
    exited = mock.Mock(returncode=1)
    with mock.patch("fusionvo.study.start.subprocess.run",
                    side_effect=lambda cmd, **kwargs: commands.append(cmd) or exited):
        with pytest.raises(RuntimeError, match="wrote no"):
            run_pretrain([], tmp_path / "nothing")
    assert "resume_interrupted=true" in commands[0]  # the pretraining run itself resumes


def test_depth_frozen_steps_keep_the_depth_start(tiny_dataset: Path, tmp_path: Path) -> None:
    ckpt = _one_step_checkpoint(tiny_dataset, tmp_path / "pretrain")
    start = {k[len("depth_net."):]: v for k, v in
             torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"].items() if k.startswith("depth_net.")}
    moved = {}
    for frozen in (0, 2):
        overrides = [*tiny_train_overrides(tiny_dataset, max_steps=2), "fusion=mlf", f"model.depth_init={ckpt}",
                     f"model.depth_frozen_steps={frozen}", "test=false", "callbacks.last_checkpoint=null",
                     "callbacks.image_panels=null", "model.ema_decay=null"]
        cfg = compose_train(overrides, run_dir=tmp_path / f"frozen{frozen}")
        from fusionvo.builders import build_trainer

        system = build_system(cfg)
        from hydra.utils import instantiate

        build_trainer(cfg).fit(system, datamodule=instantiate(cfg.data))
        weights = {k: v for k, v in system.depth_net.state_dict().items() if v.is_floating_point() and "running" not in k}
        moved[frozen] = any(not torch.equal(v.cpu(), start[k]) for k, v in weights.items())
    assert moved == {0: True, 2: False}
