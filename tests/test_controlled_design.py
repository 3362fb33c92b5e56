"""The study's controlled design: the start's depth net frozen in every row, its training disparities cached
(flips included), one pose-start rule (the trunks alone), and ``study.design`` composing the jobs."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from conftest import TINY_SIZE, compose_train, tiny_train_overrides

H, W = TINY_SIZE
POSE_ROWS = ("rgb", "depth", "early", "late", "middle", "mlf", "attention")


def _start_checkpoint(path: Path) -> Path:
    """A start checkpoint (depth net + rgb pose net) with random weights and batch-norm statistics."""
    from fusionvo.checkpoint import build_checkpoint_meta, save_model_checkpoint
    from fusionvo.models import DepthNet, RgbPose

    torch.manual_seed(11)
    depth, pose = DepthNet(), RgbPose(height=H, width=W)
    with torch.no_grad():
        for net in (depth, pose):
            for module in net.modules():
                if isinstance(module, torch.nn.BatchNorm2d):
                    module.weight.uniform_(0.5, 1.5)  # |γ| well above mlf's exchange threshold
                    module.bias.normal_(0, 0.1)
                    module.running_mean.normal_(0, 0.2)
                    module.running_var.uniform_(0.5, 2.0)
                    module.num_batches_tracked.fill_(7)
    meta = build_checkpoint_meta("rgb", pose.init_kwargs, depth.init_kwargs, min_depth=0.1, max_depth=100.0)
    return save_model_checkpoint(path, depth, pose, meta)


@pytest.fixture(scope="module")
def start(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _start_checkpoint(tmp_path_factory.mktemp("controlled") / "start" / "depth_start.ckpt")


def _frozen_depth(start: Path):
    from fusionvo.checkpoint import load_depth_init
    from fusionvo.controlled import freeze_depth_net
    from fusionvo.models import DepthNet

    net = DepthNet()
    load_depth_init(net, start)
    return freeze_depth_net(net)


def test_cached_disparities_are_the_frozen_starts_own_on_the_same_frames(
        tiny_dataset: Path, start: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every scale, target and sources, flipped snippets included, at frame stride 2; the second job
    reads the file beside the start instead of running the net."""
    import fusionvo.controlled as controlled
    from fusionvo.checkpoint import load_model_checkpoint
    from fusionvo.data import KittiOdometryDataModule

    reference, _, _ = load_model_checkpoint(start)  # the start's own depth net, eval mode
    datamodule = KittiOdometryDataModule(root=tiny_dataset, height=H, width=W, batch_size=3, num_workers=0,
                                         cache_images=True, seed=0, frame_stride=2)
    datamodule.setup("fit")
    cache = controlled.attach_disparity_cache(datamodule, _frozen_depth(start), 4, 1024, start)
    frames = sum(len(r) for r in datamodule.train_dataset().readers)
    assert cache is not None and cache.nbytes == controlled.cache_bytes([frames], H, W, 4) == frames * 130_560
    assert len(list((start.parent / "disparities").glob("*.pt"))) == 1
    flips = set()
    with torch.no_grad():
        for batch in datamodule.train_dataloader():
            batch = datamodule.on_after_batch_transfer(batch, 0)
            flips.update(batch["flipped"].tolist())
            own = reference(batch["frames"].flatten(0, 1)).disp
            for scale, cached in enumerate(batch["disparities"]):
                assert cached.shape == (3, 3, 1, H >> scale, W >> scale)
                torch.testing.assert_close(cached, own[scale].unflatten(0, (3, 3)), rtol=0, atol=1e-5)
    assert flips == {True, False}
    # another job of the same start and data: read from the file, the net not run
    monkeypatch.setattr(controlled, "compute_disparities", lambda *a, **k: pytest.fail("computed again"))
    again = KittiOdometryDataModule(root=tiny_dataset, height=H, width=W, batch_size=3, num_workers=0,
                                    cache_images=True, seed=0, frame_stride=2)
    again.setup("fit")
    read = controlled.attach_disparity_cache(again, _frozen_depth(start), 4, 1024, start)
    assert all(torch.equal(a, b) for a, b in zip(read.tables, cache.tables))
    # over the size limit: no cache, the frozen net runs on the fly
    assert controlled.attach_disparity_cache(again, _frozen_depth(start), 4, 0.1, start) is None
    assert again.train_disparities is None


def test_a_controlled_job_leaves_the_depth_net_as_it_started(tiny_dataset: Path, start: Path, tmp_path: Path) -> None:
    import lightning.pytorch as pl
    from hydra.utils import instantiate

    from fusionvo.builders import build_system

    cfg = compose_train([*tiny_train_overrides(tiny_dataset, batch_size=2, max_steps=2), "fusion=rgb",
                         f"model.depth_init={start}", "model.freeze_depth=true", f"model.pose_init={start}",
                         "model.pose_init_parts=trunks", "model.pose_lr_scale=3", "model.ema_decay=0.9"],
                        run_dir=tmp_path / "run")
    system, datamodule = build_system(cfg), instantiate(cfg.data)
    depth_before = {k: v.clone() for k, v in system.depth_net.state_dict().items()}
    pose_before = {k: v.clone() for k, v in system.pose_net.state_dict().items()}
    calls, seen = [0], []  # depth-net calls; per step: the modes, a batch with disparities, the calls in it
    plain = system.depth_net.forward
    system.depth_net.forward = lambda *args: (calls.__setitem__(0, calls[0] + 1), plain(*args))[1]

    class Record(pl.Callback):
        def on_train_batch_start(self, trainer, module, batch, batch_idx):
            calls[0] = 0

        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
            seen.append((module.training, module.depth_net.training, "disparities" in batch, calls[0]))

    trainer = pl.Trainer(max_steps=2, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                         num_sanity_val_steps=0, callbacks=[Record()], default_root_dir=tmp_path)
    trainer.fit(system, datamodule=datamodule)
    assert trainer.global_step == 2 and seen == [(True, False, True, 0)] * 2  # no depth net in a step
    after = system.depth_net.state_dict()
    assert all(torch.equal(depth_before[k], after[k]) for k in depth_before)  # weights, running stats, counters
    assert int(after["encoder.bn1.num_batches_tracked"]) == 7
    assert not any(p.requires_grad or p.grad is not None for p in system.depth_net.parameters())
    assert any(not torch.equal(pose_before[k], v) for k, v in system.pose_net.state_dict().items())
    # without the cache the frozen net runs on the same un-jittered frames
    batch = datamodule.on_after_batch_transfer(next(iter(datamodule.train_dataloader())), 0)
    cached = batch.pop("disparities")
    system.train()
    assert not system.depth_net.training
    for got, want in zip(system.training_disparities(batch), cached):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-5)
        assert not got.requires_grad


def _pose_net(name: str):
    from fusionvo.models import build_pose_net
    from fusionvo.models.attention import CrossAttentionPose

    torch.manual_seed(5)
    return CrossAttentionPose(height=H, width=W) if name == "attention" else build_pose_net(name, height=H, width=W)


def test_every_pose_net_follows_the_declared_start_rule_at_step_0(start: Path) -> None:
    """The trunks alone (the controlled design's rule): at step 0 every trunk computes the start's encoder
    on random inputs (a disparity read as a grey frame; early's disparity filters at zero), and every
    other weight is the fresh net's. (``all``, trunks and regressors: tests/test_study_validity.py.)"""
    from fusionvo.checkpoint import load_model_checkpoint
    from fusionvo.controlled import load_pose_start
    from fusionvo.models import ResNetTrunk

    _, rgb_start, _ = load_model_checkpoint(start)
    torch.manual_seed(0)
    rgb, disp = torch.rand(1, 6, H, H), torch.rand(1, 2, H, H)  # trunks take any size: 64x64 is cheaper
    grey = disp.repeat_interleave(3, dim=1)
    with torch.no_grad():
        want = {"rgb": rgb_start.encoder.encode(rgb), "grey": rgb_start.encoder.encode(grey)}
        for name in POSE_ROWS:
            net = _pose_net(name)
            fresh = {k: v.clone() for k, v in net.state_dict().items()}
            started = load_pose_start(net, start, "trunks")
            net.eval()
            trunks = {n: m for n, m in net.named_modules() if isinstance(m, ResNetTrunk)}
            assert trunks and set(started) == set(trunks), name
            for trunk in trunks.values():
                own, seen = {(3, 3): (rgb, "rgb"), (1, 1): (disp, "grey"),
                             (3, 3, 1, 1): (torch.cat([rgb, disp], 1), "rgb")}[trunk.frame_channels]
                expected = want[seen]
                if trunk.num_streams == 2:  # mlf: both streams, the disparity pair fed as 6 channels
                    own, expected = torch.cat([rgb, grey]), torch.cat([want["rgb"], want["grey"]])
                # a grey frame through the summed filters differs by rounding only
                torch.testing.assert_close(trunk.encode(own), expected, rtol=0, atol=1e-5 * float(expected.abs().max()))
            heads = [k for k in fresh if not any(k.startswith(f"{t}.") for t in trunks)]
            assert heads and all(torch.equal(net.state_dict()[k], fresh[k]) for k in heads), name


def test_the_controlled_design_composes_its_jobs(tmp_path: Path) -> None:
    from fusionvo.study import compose_job, jobs, load_study
    from fusionvo.utils.provenance import config_hash

    start = tmp_path / "start.ckpt"
    controlled, _, _ = load_study(["study.design=controlled", "study.rows=[mlf,middle]"])
    joint, _, _ = load_study(["study.design=joint", "study.rows=[mlf,middle]"])
    assert (controlled.pose_init, joint.pose_init) == ("trunks", "none")  # each design's own pose start
    assert controlled.as_config()["design"] == "controlled"
    hashes = {}
    for study in (controlled, joint):
        for job in jobs(study, start):
            cfg = compose_job(job, root_dir=tmp_path)
            frozen = study.design == "controlled"
            assert cfg.model.depth_init == str(start) and cfg.model.freeze_depth is frozen, job
            assert cfg.model.pose_init == (str(start) if frozen else None)
            assert cfg.model.pose_init_parts == ("trunks" if frozen else "all")
            assert cfg.model.depth_frozen_steps == (0 if frozen else study.depth_frozen_steps)
            hashes[study.design, job.row] = config_hash(cfg)
    assert hashes["controlled", "mlf"] != hashes["joint", "mlf"]
    for wrong, extra, says in ((["study.pose_init=start"], [], "design=controlled expected one of none, trunks"),
                               (["study.start.use=false", "study.pose_init=none"], [], "freezes the shared start"),
                               ([], ["model.freeze_depth=false"], "give it as study.design")):
        with pytest.raises(ValueError, match=says):
            load_study(["study.design=controlled", *wrong], extra)
