"""``fusionvo.export``: the depth and pose graphs, run in ONNX Runtime (or as a pt2 program), match the
PyTorch nets at batch 1 and 3 after an export at batch 2, for every registered pose net.

A graph costs 3-8 s to export on 2 cores at 64x192, so each net is exported once: the command line exports
one mlf checkpoint (make train's pose-net settings, some channels exchanged) for the module, every other
registered pose net is exported by :func:`fusionvo.export.export_graph`.
"""

from __future__ import annotations

import contextlib
import copy
import io
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

pytest.importorskip("onnx")
pytest.importorskip("onnxscript")
pytest.importorskip("onnxruntime")

import onnx  # noqa: E402

from fusionvo.checkpoint import build_checkpoint_meta, load_model_checkpoint, save_model_checkpoint  # noqa: E402
from fusionvo.export import (  # noqa: E402
    DEPTH_INPUT,
    DEPTH_OUTPUTS,
    TOLERANCE,
    PoseGraph,
    check_graph,
    example_inputs,
    export_graph,
    export_program,
    main,
    pose_input_names,
    read_metadata,
)
from fusionvo.models import POSE_NETS, ChannelExchange, DepthNet, build_pose_net  # noqa: E402

H, W = 64, 192
# make train's pose-net settings (conf/experiment/synthetic_quick.yaml), output_scale 1 so that the
# tolerance of 1e-4 is small beside the outputs (~0.1) of a fresh net
POSE_KWARGS = {"height": H, "width": W, "output_scale": 1.0, "antisymmetric": True, "normalize_rgb": "per_pair"}


def trained_looking(net: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Batch-norm statistics off their defaults (so folding them changes the convs) and a quarter of every
    exchangeable channel span below the exchange threshold (nets with channel exchange), eval mode."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.copy_(0.2 * torch.rand(module.num_features, generator=generator) - 0.1)
                module.running_var.copy_(0.5 + 1.5 * torch.rand(module.num_features, generator=generator))
        for scales in getattr(net, "exchangeable_bn_scales", list)():
            quarter = max(1, scales.numel() // 4)
            scales[:quarter] = 0.005 * torch.sign(torch.randn(quarter, generator=generator))
    return net.eval()


def pose_call(net: torch.nn.Module):
    """``net`` called with the pose graph's keyword inputs: the reference :func:`check_graph` compares with."""
    return lambda rgb_target=None, rgb_source=None, disp_target=None, disp_source=None: [
        net(rgb_target, rgb_source, disp_target, disp_source)]


@dataclass
class Exported:
    """What the command line wrote for the module's mlf checkpoint, and the nets it holds."""

    ckpt: Path
    out: Path
    stdout: str
    depth_net: DepthNet
    pose_net: torch.nn.Module


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Exported:
    tmp = tmp_path_factory.mktemp("export")
    torch.manual_seed(0)
    depth_net = trained_looking(DepthNet(normalize_input="per_image"), seed=1)
    pose_net = trained_looking(build_pose_net("mlf", **POSE_KWARGS), seed=2)
    meta = build_checkpoint_meta("mlf", pose_net.init_kwargs, depth_net.init_kwargs, image_size=(H, W))
    ckpt = save_model_checkpoint(tmp / "mlf.ckpt", depth_net, pose_net, meta)
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        main([f"ckpt={ckpt}", f"out={tmp / 'graphs'}", "format=onnx"])
    depth_net, pose_net, _ = load_model_checkpoint(ckpt)
    return Exported(ckpt, tmp / "graphs", stdout.getvalue(), depth_net, pose_net)


def test_the_command_line_writes_two_graphs_with_a_dynamic_batch_and_their_metadata(exported: Exported) -> None:
    assert sorted(p.name for p in exported.out.iterdir()) == ["depth.onnx", "pose.onnx"]  # no temporary left
    for name, inputs, outputs in (("depth", [DEPTH_INPUT], list(DEPTH_OUTPUTS)),
                                  ("pose", list(pose_input_names(exported.pose_net)), ["pose"])):
        model = onnx.load(str(exported.out / f"{name}.onnx"))
        onnx.checker.check_model(model)
        assert [v.name for v in model.graph.input] == inputs and [v.name for v in model.graph.output] == outputs
        for value in [*model.graph.input, *model.graph.output]:
            assert value.type.tensor_type.shape.dim[0].dim_param, f"{name}.onnx {value.name}: fixed batch axis"
        meta = read_metadata(exported.out / f"{name}.onnx")
        assert meta["net"] == name and meta["fusion"] == "mlf" and meta["input_size"] == f"{H}x{W}"
        assert meta["inputs"] == ",".join(inputs) and meta["checkpoint"] == "mlf.ckpt"
        assert f"wrote {exported.out / f'{name}.onnx'}" in exported.stdout
    assert read_metadata(exported.out / "depth.onnx")["max_depth"] == "100.0"
    assert "batch 1:" in exported.stdout and "batch 3:" in exported.stdout  # the command line verified them


def test_the_depth_graph_matches_pytorch_at_every_scale(exported: Exported) -> None:
    net = exported.depth_net
    diffs = check_graph(exported.out / "depth.onnx", lambda image: net(image).disp, [DEPTH_INPUT], (H, W))
    assert set(diffs) == {1, 3} and max(diffs.values()) <= TOLERANCE


def test_channel_exchange_survives_export(exported: Exported) -> None:
    net = exported.pose_net
    exchanged = sum(c.exchanged for c in net.exchange_counts())
    assert exchanged > 0
    assert read_metadata(exported.out / "pose.onnx")["exchanged_channels"] == str(exchanged)
    names = pose_input_names(net)
    diffs = check_graph(exported.out / "pose.onnx", pose_call(net), names, (H, W))
    assert max(diffs.values()) <= TOLERANCE
    # the match is not one the exchange could be missing from: without it the net answers otherwise
    unexchanged = copy.deepcopy(net)
    for module in unexchanged.modules():
        if isinstance(module, ChannelExchange):
            module.allowed.zero_()
    feed = example_inputs(names, 3, (H, W), seed=3)
    with torch.no_grad():
        assert float((net(*feed.values()) - unexchanged(*feed.values())).abs().max()) > 100 * TOLERANCE


@pytest.mark.parametrize("name", list(POSE_NETS))
def test_every_registered_pose_net_matches_pytorch(name: str, exported: Exported, tmp_path: Path) -> None:
    if name == "mlf":  # the command line's export of the module's checkpoint
        net, path = exported.pose_net, exported.out / "pose.onnx"
    else:
        torch.manual_seed(0)
        net = trained_looking(build_pose_net(name, **POSE_KWARGS), seed=3)
        meta = build_checkpoint_meta(name, net.init_kwargs, exported.depth_net.init_kwargs, image_size=(H, W))
        path = export_graph("pose", exported.depth_net, net, meta, tmp_path / "pose.onnx", verify=False).path
        assert read_metadata(path)["fusion"] == name
    diffs = check_graph(path, pose_call(net), pose_input_names(net), (H, W))
    assert set(diffs) == {1, 3} and max(diffs.values()) <= TOLERANCE, diffs


def test_the_mlf_program_runs_at_batch_1(exported: Exported) -> None:
    """The program both formats are made from, run as it is (what a pt2 file loads to): mlf with exchange,
    not antisymmetric, traced at batch 2, at batch 1 and 3 (no batch assertion left in it)."""
    torch.manual_seed(0)
    net = trained_looking(build_pose_net("mlf", height=H, width=W, output_scale=1.0), seed=4)
    names = pose_input_names(net)
    module = export_program(PoseGraph(net), example_inputs(names, 2, (H, W))).module()
    for batch in (1, 3):
        feed = example_inputs(names, batch, (H, W), seed=batch)
        with torch.no_grad():
            assert float((module(**feed) - net(*feed.values())).abs().max()) <= TOLERANCE


def run_main(argv: list[str], capfd: pytest.CaptureFixture) -> tuple[int, str]:
    """``main(argv)``: (exit code, the one ``error:`` line of stderr)."""
    code = 0
    try:
        main(argv)
    except SystemExit as exited:
        code = exited.code if isinstance(exited.code, int) else 1
    out, err = capfd.readouterr()
    assert "Traceback" not in err + out, err
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, err
    return code, errors[0]


def test_bad_input_is_one_line(exported: Exported, tmp_path: Path, capfd: pytest.CaptureFixture) -> None:
    garbage = tmp_path / "notes.ckpt"
    garbage.write_text("not a checkpoint\n")
    cases = {
        "missing ckpt": ([f"ckpt={tmp_path / 'nope.ckpt'}"], str(tmp_path / "nope.ckpt")),
        "unreadable ckpt": ([f"ckpt={garbage}"], str(garbage)),
        "unknown format": ([f"ckpt={exported.ckpt}", "format=torchscript"], "format='torchscript'"),
        "unwritable out": ([f"ckpt={exported.ckpt}", f"out={garbage}/graphs"], f"out={garbage}/graphs"),
        "no ckpt": ([], "ckpt is required"),
    }
    for case, (argv, named) in cases.items():
        code, line = run_main(argv, capfd)
        assert code == 2 and named in line, (case, line)


class TinyPose(torch.nn.Module):
    """A stand-in pose net on the RGB pair (one conv): a graph that exports in a second."""

    uses_rgb, uses_depth = True, False

    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(6, 6, 3, stride=8)

    def forward(self, rgb_target, rgb_source, disp_target=None, disp_source=None):
        return self.conv(torch.cat([rgb_target, rgb_source], 1)).mean(dim=(2, 3))


def test_a_verified_graph_is_written_and_one_that_fails_is_not(exported: Exported, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    import fusionvo.export as export

    meta = {"image_size": [H, W], "pose_net": {"name": "tiny"}}
    for fmt in ("pt2", "onnx"):  # verified, written, its metadata read back
        graph = export_graph("pose", exported.depth_net, TinyPose(), meta, tmp_path / f"pose.{fmt}", fmt=fmt)
        assert set(graph.max_abs_diff) == {1, 3} and max(graph.max_abs_diff.values()) <= TOLERANCE
        assert read_metadata(graph.path)["inputs"] == "rgb_target,rgb_source"
        graph.path.unlink()
    path = tmp_path / "pose.onnx"
    monkeypatch.setattr(export, "_pose_reference", lambda net: lambda **inputs: [net(**inputs) + 1.0])
    with pytest.raises(export.ExportMismatch, match=r"pose.onnx: at batch 1 .* by up to 1 \(tolerance 0.0001\); nothing written"):
        export_graph("pose", exported.depth_net, TinyPose(), meta, path)
    assert list(tmp_path.iterdir()) == []  # neither the graph nor its temporary


def test_a_failed_verification_is_one_line_and_exit_code_1(exported: Exported, tmp_path: Path,
                                                           capfd: pytest.CaptureFixture,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    import fusionvo.export as export

    def mismatch(*args, **kwargs):
        raise export.ExportMismatch("pose.onnx: at batch 1 its outputs differ from PyTorch's by up to 1; nothing written")

    monkeypatch.setattr(export, "export_checkpoint", mismatch)
    code, line = run_main([f"ckpt={exported.ckpt}", f"out={tmp_path}"], capfd)
    assert code == 1 and line == "error: pose.onnx: at batch 1 its outputs differ from PyTorch's by up to 1; nothing written"
