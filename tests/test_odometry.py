"""fusionvo.odometry: whole-sequence inference with freshly initialised tiny nets (64×192)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from conftest import compose_train, tiny_train_overrides
from fusionvo.checkpoint import build_checkpoint_meta, load_model_checkpoint, save_model_checkpoint
from fusionvo.geometry import invert_transform, pose_vec_to_mat
from fusionvo.models import DepthNet, build_pose_net
from fusionvo.odometry import default_out_dir, infer_relative_poses, run_odometry
from fusionvo.trajectory import load_kitti_poses

H, W = 64, 192
K = np.array([[120.0, 0.0, 96.0], [0.0, 120.0, 32.0], [0.0, 0.0, 1.0]])


def forward_motion(n: int, step: float = 0.8) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses driving straight ahead (+z) with a slight left drift."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = step * np.arange(n)
    poses[:, 0, 3] = 0.05 * np.arange(n) ** 1.5
    return poses


def write_sequence(root: Path, name: str, n: int, with_poses: bool, seed: int) -> None:
    """A tiny KITTI-layout sequence: a random texture sliding and zooming as the camera advances."""
    rng = np.random.default_rng(seed)
    texture = cv2.resize(rng.integers(0, 256, (40, 120, 3), dtype=np.uint8), (4 * W, 4 * H),
                         interpolation=cv2.INTER_CUBIC)
    folder = root / "sequences" / name / "image_2"
    folder.mkdir(parents=True)
    for t in range(n):
        zoom = 1.0 + 0.04 * t
        h, w = int(2 * H / zoom), int(2 * W / zoom)
        y0, x0 = (4 * H - h) // 2, (4 * W - w) // 2 + 3 * t
        frame = cv2.resize(texture[y0:y0 + h, x0:x0 + w], (W, H), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(folder / f"{t:06d}.png"), frame)
    P2 = np.concatenate([K, np.zeros((3, 1))], axis=1)
    (root / "sequences" / name / "calib.txt").write_text("P2: " + " ".join(f"{v:.6e}" for v in P2.ravel()) + "\n")
    if with_poses:
        (root / "poses").mkdir(exist_ok=True)
        np.savetxt(root / "poses" / f"{name}.txt", forward_motion(n)[:, :3, :].reshape(n, 12), fmt="%.9e")


@pytest.fixture(scope="module")
def nets() -> tuple[DepthNet, nn.Module]:
    torch.manual_seed(0)
    return DepthNet().eval(), build_pose_net("mlf", height=H, width=W).eval()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("kitti_tiny")
    write_sequence(root, "09", 11, with_poses=True, seed=1)
    write_sequence(root, "10", 6, with_poses=False, seed=2)
    return root


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory, nets) -> Path:
    depth_net, pose_net = nets
    meta = build_checkpoint_meta("mlf", {"threshold": 0.02}, image_size=[H, W])
    run_dir = tmp_path_factory.mktemp("run")
    return save_model_checkpoint(run_dir / "checkpoints" / "best.ckpt", depth_net, pose_net, meta)


def random_frames(n: int) -> torch.Tensor:
    return torch.rand(n, 3, H, W, generator=torch.Generator().manual_seed(3))


def test_depth_once_per_frame_and_batching_does_not_change_poses(nets) -> None:
    depth_net, _ = nets
    pose_net = build_pose_net("rgb", height=H, width=W).eval()  # one stream: the cheapest real pose net
    frames = random_frames(5)
    seen: list[int] = []
    hook = depth_net.register_forward_hook(lambda module, args, output: seen.append(args[0].shape[0]))
    try:
        results = {b: infer_relative_poses(depth_net, pose_net, frames.__getitem__, 5, batch_size=b)[0]
                   for b in (1, 3, 8)}
    finally:
        hook.remove()
    # 5 frames: batch 1 -> 1+1, 1, 1, 1; batch 3 -> 3+1, 1; batch 8 -> 5 (each frame exactly once)
    assert seen == [2, 1, 1, 1, 4, 1, 5]
    # The same motions as running the nets pair by pair, in the documented convention:
    # pose_net(target=t, source=t+1) = T_t→t+1 and M_t = T^-1.
    with torch.no_grad():
        disp = depth_net(frames).disp[0]
        vec = pose_net(frames[:-1], frames[1:], disp[:-1], disp[1:])
    expected = invert_transform(pose_vec_to_mat(vec.double(), pose_net.rotation)).numpy()
    for b, motions in results.items():
        assert motions.shape == (4, 4, 4) and motions.dtype == np.float64
        np.testing.assert_allclose(motions, expected, atol=2e-5, err_msg=f"batch_size={b}")


class ForwardPoseNet(nn.Module):
    """Test double: always reports T_t→t+1 for a camera that moved 1 m forward and yawed 0.1 rad."""

    rotation = "axisangle"

    def forward(self, rgb_target, rgb_source, disp_target, disp_source):
        motion = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.1, 0.0]], dtype=torch.float64)  # camera t+1 in camera t
        T = invert_transform(pose_vec_to_mat(motion, "axisangle"))  # so a point maps X_s = T · X_t
        vec = torch.cat([T[:, :3, 3], torch.tensor([[0.0, -0.1, 0.0]], dtype=torch.float64)], dim=1)
        return vec.float().expand(rgb_target.shape[0], 6)


def test_chaining_follows_the_pose_convention(nets) -> None:
    depth_net, _ = nets
    motions, _ = infer_relative_poses(depth_net, ForwardPoseNet(), random_frames(5).__getitem__, 5, batch_size=2)
    c, s = np.cos(0.1), np.sin(0.1)
    expected = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 1], [0, 0, 0, 1]])
    np.testing.assert_allclose(motions, np.broadcast_to(expected, (4, 4, 4)), atol=1e-6)


def test_run_odometry_writes_trajectories_depth_and_metrics(checkpoint: Path, dataset: Path) -> None:
    summary = run_odometry(checkpoint, dataset, seqs=[9, "10"], batch_size=4, save_depth=True, progress=False)
    out = summary["out_dir"]
    assert out == default_out_dir(checkpoint) == checkpoint.parents[1] / "odometry" / "best"
    for name, n in (("09", 11), ("10", 6)):
        lines = (out / f"{name}.txt").read_text().splitlines()
        assert len(lines) == n and all(len(line.split()) == 12 for line in lines)
        poses, _ = load_kitti_poses(out / f"{name}.txt")
        assert np.isfinite(poses).all()
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
        pngs = sorted((out / "depth" / name).glob("*.png"))
        assert [p.name for p in pngs] == [f"{t:06d}.png" for t in range(n)]
        depth = cv2.imread(str(pngs[-1]), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == (H, W)
        metres = depth / 256.0
        assert 0.1 - 1 / 256 <= metres.min() and metres.max() <= 100.0 + 1 / 256  # within [min, max]_depth
    record = json.loads((out / "metrics.json").read_text())
    assert set(record["test"]) == {"09", "average"} and record["no_ground_truth"] == ["10"]
    assert record["fusion"] == "mlf" and record["alignment"] == "7dof"
    assert np.isfinite(record["test"]["09"]["ate_rmse"]) and record["test"]["09"]["ate_rmse"] >= 0
    assert record["timing"]["09"]["pairs"] == 10 and record["timing"]["09"]["model_ms_per_pair"] > 0


def test_cli_bf16_and_out_dir(checkpoint: Path, dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "odo"
    done = subprocess.run(
        [sys.executable, "-m", "fusionvo.odometry", f"ckpt={checkpoint}", f"data.root={dataset}", "seqs=[9]",
         f"out_dir={out}", "precision=bf16", "batch_size=3", "progress=false"],
        capture_output=True, text=True, timeout=180, cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "ms/pair" in done.stdout and "t_rel" in done.stdout
    poses, _ = load_kitti_poses(out / "09.txt")
    assert poses.shape == (11, 4, 4) and np.isfinite(poses).all()
    assert json.loads((out / "metrics.json").read_text())["precision"] == "bf16"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["odo"]  # Hydra left no outputs/ behind


def test_clear_errors(checkpoint: Path, dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        run_odometry(tmp_path / "nope.ckpt", dataset, seqs=[9], progress=False)
    bare = tmp_path / "bare.ckpt"
    torch.save({"state_dict": {}}, bare)
    with pytest.raises(ValueError, match="not a fusionvo checkpoint"):
        run_odometry(bare, dataset, seqs=[9], progress=False)
    with pytest.raises(FileNotFoundError, match=r"sequences/05.*sequences present: \['09', '10'\]"):
        run_odometry(checkpoint, dataset, seqs=[5], out_dir=tmp_path / "o", progress=False)
    with pytest.raises(ValueError, match="precision='fp16'"):
        run_odometry(checkpoint, dataset, seqs=[9], precision="fp16", progress=False)
    depth_net, pose_net, meta = load_model_checkpoint(checkpoint)
    oracle = save_model_checkpoint(tmp_path / "oracle.ckpt", depth_net, pose_net, {**meta, "depth_source": "ground_truth"})
    with pytest.raises(ValueError, match=r"sequences/09: no depth/ folder, and the checkpoint's pose net was "
                                         r"trained on depth_source=ground_truth"):
        run_odometry(oracle, dataset, seqs=[9], out_dir=tmp_path / "o2", progress=False)
    done = subprocess.run([sys.executable, "-m", "fusionvo.odometry", f"ckpt={tmp_path / 'nope.ckpt'}",
                           f"data.root={dataset}"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.strip() == f"error: ckpt={tmp_path / 'nope.ckpt'}: checkpoint file not found"


@pytest.mark.parametrize("variant", ["mlf", "mlf_gt_depth"])
def test_odometry_on_a_runs_checkpoint_gives_its_test_stage_trajectory(variant: str, tiny_dataset: Path,
                                                                       tmp_path: Path) -> None:
    """The test stage (FusionVOSystem) and fusionvo.odometry run one pipeline, fusionvo.inference: on the
    run's best.ckpt odometry writes the trajectory the test stage wrote, number for number. Both in the
    same precision (fp32: a bf16-mixed test stage autocasts fp32 weights, odometry's bf16 rounds the
    weights themselves) and with the same pairs per pose-net call (data.eval_batch_size=4). The oracle row
    (depth_source=ground_truth) gets the sequence's true depth in both."""
    from fusionvo.train import train

    run_dir = tmp_path / "run"
    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=1), f"variant={variant}", "trainer.precision=32-true",
                 "callbacks.last_checkpoint=null"]
    train(compose_train(overrides, run_dir=run_dir))
    test_stage, _ = load_kitti_poses(run_dir / "trajectories" / "04.txt")
    summary = run_odometry(run_dir / "checkpoints" / "best.ckpt", tiny_dataset, seqs=["04"], out_dir=tmp_path / "odo",
                           batch_size=4, precision="fp32", progress=False)
    odometry, _ = load_kitti_poses(tmp_path / "odo" / "04.txt")
    assert test_stage.shape == (8, 4, 4) and np.abs(test_stage[-1, :3, 3]).max() > 0  # it moved
    np.testing.assert_array_equal(odometry, test_stage)
    np.testing.assert_allclose(summary["results"][0].poses, test_stage, rtol=0, atol=1e-6)
    if variant == "mlf_gt_depth":  # the true depth is what the pose net got: its prediction gives other poses
        depth_net, pose_net, meta = load_model_checkpoint(run_dir / "checkpoints" / "best.ckpt")
        assert meta["depth_source"] == "ground_truth"
        predicted = save_model_checkpoint(tmp_path / "predicted.ckpt", depth_net, pose_net,
                                          {**meta, "depth_source": "predicted"})
        run_odometry(predicted, tiny_dataset, seqs=["04"], out_dir=tmp_path / "fed", batch_size=4, precision="fp32",
                     progress=False)
        fed, _ = load_kitti_poses(tmp_path / "fed" / "04.txt")
        assert np.abs(fed - test_stage).max() > 1e-4
