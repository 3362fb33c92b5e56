"""A user's own pose net, by config: docs/extending.md's example trains, reloads in odometry (with consent),
and is a row of a study report; the seventh strategy, cross-attention, does what it claims."""

from __future__ import annotations

import json
import re
import shutil
import sys
from pathlib import Path

import pytest
import torch

from conftest import compose_train, tiny_train_overrides

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def user_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """docs/extending.md's worked example, written as the package ``my_fusion`` outside fusionvo."""
    code = re.search(r"```python\n(.*?)```", (REPO / "docs" / "extending.md").read_text(), flags=re.DOTALL)
    assert code is not None and len(code.group(1).splitlines()) <= 60
    package = tmp_path / "user_code" / "my_fusion"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(code.group(1))
    monkeypatch.syspath_prepend(str(package.parent))
    yield "my_fusion"
    sys.modules.pop("my_fusion", None)


def test_a_users_pose_net_trains_reloads_with_consent_and_is_a_report_row(
        user_package: str, tiny_dataset: Path, tmp_path: Path) -> None:
    from fusionvo.checkpoint import CheckpointError, read_checkpoint
    from fusionvo.config_checks import validate_config
    from fusionvo.odometry import run_odometry
    from fusionvo.report import build_table, collect_runs
    from fusionvo.train import train

    sweep = tmp_path / "sweep"
    runs = {"0": ["fusion=rgb"], "1": ["fusion=custom", f"fusion.pose_net._target_={user_package}.GatedFusion",
                                       "fusion.name=gated", "+fusion.pose_net.gate_weight=0.5"]}
    for job, overrides in runs.items():
        cfg = compose_train([*tiny_train_overrides(tiny_dataset, max_steps=2), *overrides,
                             "callbacks.last_checkpoint=null"], run_dir=sweep / job)
        validate_config(cfg)
        train(cfg)
    metrics = json.loads((sweep / "1" / "metrics.json").read_text())
    assert metrics["status"] == "ok" and metrics["fusion"] == "gated"
    # its own loss term reached the training loss and the log: 0.5 * sigmoid(0) = 0.25 at the start
    log = (sweep / "1" / "csv" / "metrics.csv").read_text().splitlines()
    column = log[0].split(",").index("train/extra/gate_l1")
    first = next(float(row.split(",")[column]) for row in log[1:] if row.split(",")[column])
    assert first == pytest.approx(0.25, abs=1e-3)
    # the checkpoint records the import path and kwargs
    best = sweep / "1" / "checkpoints" / "best.ckpt"
    meta = read_checkpoint(best)["fusionvo"]["pose_net"]
    assert meta["_target_"] == "my_fusion.GatedFusion" and meta["gate_weight"] == 0.5 and meta["name"] == "gated"
    # odometry imports the user's code only with consent
    with pytest.raises(CheckpointError, match=r"my_fusion\.GatedFusion .*allow_import=my_fusion") as refused:
        run_odometry(best, tiny_dataset, seqs=["04"], out_dir=tmp_path / "odo", progress=False)
    assert "\n" not in str(refused.value)
    summary = run_odometry(best, tiny_dataset, seqs=["04"], out_dir=tmp_path / "odo", progress=False,
                           allow_import="my_fusion")
    trained = (sweep / "1" / "trajectories" / "04.txt").read_text().split()
    reloaded = (Path(summary["out_dir"]) / "04.txt").read_text().split()
    assert [float(x) for x in reloaded] == pytest.approx([float(x) for x in trained], abs=1e-5)
    # a two-job study report shows its row beside rgb's
    table = build_table(collect_runs(sweep))
    assert {row.label for row in table.rows if row.kind == "variant"} == {"rgb", "gated"}


def test_a_pose_net_that_cannot_be_imported_is_one_line(tiny_dataset: Path, tmp_path: Path) -> None:
    from fusionvo.config_checks import ConfigError, validate_config

    for target, message in [("no_such_package.Fusion", "cannot import it (ModuleNotFoundError"),
                            ("fusionvo.models.DepthNet", "not a fusionvo.models.PoseNet subclass")]:
        cfg = compose_train([*tiny_train_overrides(tiny_dataset), "fusion=custom",
                             f"fusion.pose_net._target_={target}"], run_dir=tmp_path)
        with pytest.raises(ConfigError, match=re.escape(f"fusion.pose_net._target_='{target}': ") + ".*" +
                           re.escape(message)):
            validate_config(cfg)
    cfg = compose_train([*tiny_train_overrides(tiny_dataset), "fusion=custom"], run_dir=tmp_path)
    with pytest.raises(ConfigError, match=r"fusion.pose_net._target_ is not set"):
        validate_config(cfg)


def _inputs(batch: int = 2, size: tuple[int, int] = (64, 192)) -> list[torch.Tensor]:
    torch.manual_seed(1)
    return [torch.rand(batch, 3, *size), torch.rand(batch, 3, *size), torch.rand(batch, 1, *size),
            torch.rand(batch, 1, *size)]


def test_cross_attention_with_its_depth_path_closed_is_the_rgb_net() -> None:
    from fusionvo.models import RgbPose
    from fusionvo.models.attention import CrossAttentionPose

    torch.manual_seed(0)
    net, rgb = CrossAttentionPose(height=64, width=192).eval(), RgbPose(height=64, width=192).eval()
    rgb.encoder.load_state_dict(net.rgb_encoder.state_dict())
    rgb.regressor.load_state_dict(net.regressor.state_dict())
    x = _inputs()
    # as built: the output projection is zero, so the depth stream changes nothing, whatever it sees
    assert torch.equal(net(*x), rgb(x[0], x[1]))
    assert torch.equal(net(*x[:2], torch.zeros_like(x[2]), torch.ones_like(x[3])), rgb(x[0], x[1]))
    # opened, the depth stream moves the pose
    torch.nn.init.normal_(net.out.weight, std=0.05)
    assert (net(*x) - rgb(x[0], x[1])).abs().max() > 1e-4


def test_cross_attention_reads_every_depth_position_by_content() -> None:
    from fusionvo.models.attention import CrossAttentionPose

    torch.manual_seed(0)
    net = CrossAttentionPose(height=64, width=192, heads=2, dim=8).eval()
    rgb_map, depth_map = torch.randn(1, 512, 2, 6), torch.randn(1, 512, 2, 6)
    attended = net.attend(rgb_map, depth_map)
    assert attended.shape == (1, 512, 2, 6)
    torch.nn.init.eye_(net.out.weight.view(512, 8)[:8])  # read the values straight out
    # a depth map whose every position holds the same feature: every RGB position attends to that value
    uniform = depth_map[:, :, :1, :1].expand_as(depth_map).contiguous()
    attended = net.attend(rgb_map, uniform)
    expected = net.out(net.value(uniform))
    torch.testing.assert_close(attended, expected, rtol=1e-5, atol=1e-5)
    # moving one depth position changes the attended features everywhere (global, not pixel-aligned)
    moved = depth_map.clone()
    moved[:, :, 1, 5] += 3.0
    change = (net.attend(rgb_map, moved) - net.attend(rgb_map, depth_map)).abs().amax(dim=1)
    assert bool((change > 0).all())


def test_cross_attention_starts_as_the_shared_starts_rgb_pose_net(tmp_path: Path) -> None:
    from fusionvo.checkpoint import build_checkpoint_meta, load_pose_init, save_model_checkpoint
    from fusionvo.models import DepthNet, RgbPose
    from fusionvo.models.attention import CrossAttentionPose

    torch.manual_seed(3)
    start = RgbPose(height=64, width=192).eval()
    path = save_model_checkpoint(tmp_path / "start.ckpt", DepthNet(), start,
                                 build_checkpoint_meta("rgb", start.init_kwargs, DepthNet().init_kwargs))
    net = CrossAttentionPose(height=64, width=192).eval()
    started = load_pose_init(net, path)
    assert {"rgb_encoder", "regressor"} <= set(started)
    x = _inputs()
    torch.testing.assert_close(net(*x), start(x[0], x[1]), rtol=0, atol=0)
    shutil.rmtree(tmp_path, ignore_errors=True)
