"""The synthetic KITTI-format generator: layout, determinism, photo-consistency, GT depth, motion."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from fusionvo.data.synthetic import (
    SyntheticConfig,
    dataset_fingerprint,
    ensure_synthetic_dataset,
    generate_dataset,
    generate_trajectory,
    intrinsics,
)
from fusionvo.data.synthetic import writer as synthetic_writer
from fusionvo.data.synthetic.__main__ import main as cli_main
from fusionvo.data.synthetic.__main__ import parse_args
from fusionvo.data.synthetic.conditions import plan_conditions
from fusionvo.data.synthetic.sequence import build_sequence_renderer
from fusionvo.geometry import view_synthesis

TINY = dict(height=64, width=192, num_train=1, num_val=1, num_test=1, frames=(6, 9), workers=2)


def _read_pose_file(path: Path) -> np.ndarray:
    rows = np.loadtxt(path, ndmin=2)
    assert rows.shape[1] == 12, f"{path}: expected 12 numbers a line"
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3] = rows.reshape(-1, 3, 4)
    return poses


def _read_calib_K(path: Path) -> np.ndarray:
    rows = {line.split(":")[0]: np.array(line.split()[1:], dtype=float) for line in path.read_text().splitlines()}
    return rows["P2"].reshape(3, 4)[:, :3]


def _image(seq: Path, i: int) -> np.ndarray:
    bgr = cv2.imread(str(seq / "image_2" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    return bgr[..., ::-1].astype(np.float32) / 255.0


def _depth(seq: Path, i: int) -> np.ndarray:
    raw = cv2.imread(str(seq / "depth" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    return raw.astype(np.float32) / 256.0


def _all_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> tuple[SyntheticConfig, Path]:
    cfg = SyntheticConfig(**TINY)
    return cfg, generate_dataset(cfg, tmp_path_factory.mktemp("syn") / "a", progress=False)


@pytest.fixture(scope="module")
def normal_sequence(tmp_path_factory) -> Path:
    """One 96x320 sequence without hard cases (photo-consistency holds on normal sections)."""
    cfg = SyntheticConfig(num_train=1, num_val=0, num_test=0, frames=(6, 6), hard_cases=False, seed=3, workers=1)
    root = generate_dataset(cfg, tmp_path_factory.mktemp("syn") / "normal", progress=False)
    return root / "sequences" / "00"


def test_layout(tiny_dataset):
    cfg, root = tiny_dataset
    splits = json.loads((root / "splits.json").read_text())
    assert splits == {"train": ["00"], "val": ["01"], "test": ["02"]}
    assert (root / "fingerprint.txt").read_text().strip() == dataset_fingerprint(cfg)
    K_expected = intrinsics(64, 192)
    for name in ("00", "01", "02"):
        seq = root / "sequences" / name
        poses = _read_pose_file(root / "poses" / f"{name}.txt")
        n = len(poses)
        assert cfg.frames[0] <= n <= cfg.frames[1]
        assert sorted(p.name for p in (seq / "image_2").iterdir()) == [f"{i:06d}.png" for i in range(n)]
        assert sorted(p.name for p in (seq / "depth").iterdir()) == [f"{i:06d}.png" for i in range(n)]
        image = cv2.imread(str(seq / "image_2" / "000000.png"), cv2.IMREAD_UNCHANGED)
        assert image.shape == (64, 192, 3) and image.dtype == np.uint8
        depth = _depth(seq, 0)
        assert depth.shape == (64, 192)
        assert 0.3 < (depth > 0).mean() < 1.0  # sky (and depth edges) are 0, the rest valid
        assert depth.max() <= cfg.max_distance
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
        # Rotations are orthonormal; steps are driving-sized.
        R = poses[:, :3, :3]
        np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-7)
        steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        assert np.all((steps > 0.5) & (steps < 1.5))
        assert np.all(poses[1:, 2, 3] > 0)  # driving forward (+z)
        times = np.loadtxt(seq / "times.txt")
        np.testing.assert_allclose(times, np.arange(n) * 0.1, atol=1e-9)
        lines = (seq / "calib.txt").read_text().splitlines()
        assert [line.split(":")[0] for line in lines[:4]] == ["P0", "P1", "P2", "P3"]
        assert all(len(line.split()) == 13 for line in lines)
        np.testing.assert_allclose(_read_calib_K(seq / "calib.txt"), K_expected, rtol=1e-10)
        cond = json.loads((seq / "conditions.json").read_text())
        assert len(cond["gain"]) == n and len(cond["label"]) == n


def test_intrinsics_scale_kitti_p2():
    K = intrinsics(96, 320)
    np.testing.assert_allclose(K[0], [718.856 * 320 / 1241, 0, 607.1928 * 320 / 1241])
    np.testing.assert_allclose(K[1], [0, 718.856 * 96 / 376, 185.2157 * 96 / 376])


def test_deterministic_across_runs_and_worker_counts(tiny_dataset, tmp_path):
    cfg, root = tiny_dataset
    again = generate_dataset(SyntheticConfig(**{**TINY, "workers": 1}), tmp_path / "b", progress=False)
    first, second = _all_files(root), _all_files(again)
    assert first.keys() == second.keys()
    differing = [k for k in first if first[k] != second[k]]
    assert differing == []


def test_different_seed_different_images(tiny_dataset, tmp_path):
    cfg, root = tiny_dataset
    other = generate_dataset(SyntheticConfig(**{**TINY, "seed": 1, "num_val": 0, "num_test": 0}), tmp_path / "c",
                             progress=False)
    assert dataset_fingerprint(SyntheticConfig(**{**TINY, "seed": 1})) != dataset_fingerprint(cfg)
    a = _image(root / "sequences" / "00", 0)
    b = _image(other / "sequences" / "00", 0)
    assert np.abs(a - b).mean() > 0.03


def test_ensure_reuses_matching_dataset_and_regenerates_otherwise(tmp_path):
    cfg = SyntheticConfig(**{**TINY, "num_val": 0, "num_test": 0, "frames": (3, 3)})
    out = ensure_synthetic_dataset(cfg, tmp_path / "d", progress=False)
    marker = out / "sequences" / "00" / "image_2" / "000000.png"
    stamp = marker.stat().st_mtime_ns
    assert ensure_synthetic_dataset(cfg, out, progress=False) == out
    assert marker.stat().st_mtime_ns == stamp  # matched: not regenerated
    # workers does not change the bytes, so it does not change the fingerprint.
    assert dataset_fingerprint(SyntheticConfig(**{**TINY, "num_val": 0, "num_test": 0, "frames": (3, 3), "workers": 1})) \
        == dataset_fingerprint(cfg)
    cfg2 = SyntheticConfig(**{**TINY, "num_val": 0, "num_test": 0, "frames": (4, 4)})
    ensure_synthetic_dataset(cfg2, out, progress=False)
    assert (out / "fingerprint.txt").read_text().strip() == dataset_fingerprint(cfg2)
    assert len(list((out / "sequences" / "00" / "image_2").iterdir())) == 4
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary leftovers


def test_interrupted_generation_leaves_nothing_that_looks_complete(tmp_path, monkeypatch):
    cfg = SyntheticConfig(**{**TINY, "num_val": 0, "num_test": 0, "frames": (3, 3), "workers": 1})
    calls = {"n": 0}
    real = synthetic_writer._render_chunk

    def dying(task):
        calls["n"] += 1
        real(task)
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(synthetic_writer, "_render_chunk", dying)
    with pytest.raises(KeyboardInterrupt):
        ensure_synthetic_dataset(cfg, tmp_path / "e", progress=False)
    assert calls["n"] == 1
    assert not (tmp_path / "e").exists()
    assert list(tmp_path.iterdir()) == []


def test_stale_partial_of_a_killed_run_is_removed(tmp_path):
    import subprocess

    dead = subprocess.Popen(["true"])
    dead.wait()  # a pid that no longer exists
    stale = tmp_path / f".f.partial-{dead.pid}-deadbeef"
    (stale / "sequences").mkdir(parents=True)
    cfg = SyntheticConfig(**{**TINY, "num_val": 0, "num_test": 0, "frames": (2, 2), "workers": 1})
    ensure_synthetic_dataset(cfg, tmp_path / "f", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_refuses_to_overwrite_foreign_directory(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not a synthetic dataset"):
        ensure_synthetic_dataset(SyntheticConfig(**TINY), foreign, progress=False)
    assert (foreign / "notes.txt").read_text() == "keep me"


def _warp_errors(seq: Path, t: int) -> tuple[float, float, float]:
    """Mean |I_t - warp(I_{t+1})| on valid non-occluded pixels with the GT pose and with the identity."""
    poses = _read_pose_file(seq.parent.parent / "poses" / f"{seq.name}.txt")
    K = torch.from_numpy(_read_calib_K(seq / "calib.txt")).float()[None]
    to_t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).float()  # noqa: E731
    target, source = to_t(_image(seq, t)).permute(2, 0, 1)[None], to_t(_image(seq, t + 1)).permute(2, 0, 1)[None]
    d_t, d_s = to_t(_depth(seq, t))[None, None], to_t(_depth(seq, t + 1))[None, None]
    # T_target->source = inverse(P_source) @ P_target for camera-to-world P.
    T = to_t(np.linalg.inv(poses[t + 1]) @ poses[t])[None]
    gt = view_synthesis(source, d_t, T, K)
    sampled = torch.nn.functional.grid_sample(d_s, gt.grid, mode="nearest", align_corners=False)
    ratio = gt.projected_depth / sampled.clamp(min=1e-3)
    ok = gt.valid & (d_t > 0) & (sampled > 0) & ((ratio - 1).abs() < 0.05)
    identity = view_synthesis(source, d_t, torch.eye(4)[None], K)
    err = lambda w: (w - target).abs().mean(1, keepdim=True)[ok].mean().item()  # noqa: E731
    return err(gt.warped), err(identity.warped), ok.float().mean().item()


def test_photo_consistency_with_ground_truth_pose_and_depth(normal_sequence):
    for t in range(0, 5, 2):
        gt_err, identity_err, valid = _warp_errors(normal_sequence, t)
        assert valid > 0.4, f"frame {t}: only {valid:.2f} of the pixels are valid and non-occluded"
        assert gt_err < 0.03, f"frame {t}: photometric error {gt_err:.4f} with the ground truth"
        assert identity_err >= 2 * gt_err, f"frame {t}: identity {identity_err:.4f} vs GT {gt_err:.4f}"


def test_gt_depth_reprojects_onto_next_frame(normal_sequence):
    """Back-project frame t's depth with K, move it by the GT pose: frame t+1's depth agrees there."""
    seq = normal_sequence
    poses = _read_pose_file(seq.parent.parent / "poses" / f"{seq.name}.txt")
    K = _read_calib_K(seq / "calib.txt")
    for t in range(3):
        d_t, d_s = _depth(seq, t), _depth(seq, t + 1)
        h, w = d_t.shape
        v, u = np.nonzero(d_t > 0)
        z = d_t[v, u]
        points = np.linalg.inv(K) @ np.stack([u * z, v * z, z])
        T = np.linalg.inv(poses[t + 1]) @ poses[t]
        moved = T[:3, :3] @ points + T[:3, 3:]
        proj = K @ moved
        us, vs = np.round(proj[0] / proj[2]).astype(int), np.round(proj[1] / proj[2]).astype(int)
        inside = (us >= 0) & (us < w) & (vs >= 0) & (vs < h) & (moved[2] > 0)
        seen = d_s[vs[inside], us[inside]]
        keep = seen > 0
        ratio = moved[2][inside][keep] / seen[keep]
        agree = np.abs(ratio - 1) < 0.05
        assert inside.mean() > 0.6  # forward motion pushes the near ground out of view
        assert agree.mean() > 0.9, f"frame {t}: only {agree.mean():.3f} of the reprojected depths agree"
        # Moving by the identity instead breaks the agreement for a clearly larger share of pixels.
        still = d_s[v, u]
        both = still > 0
        assert (np.abs(z[both] / still[both] - 1) < 0.05).mean() < agree.mean() - 0.05


def _heading(poses: np.ndarray) -> np.ndarray:
    forward = poses[:, :3, 2]
    return np.unwrap(np.arctan2(forward[:, 0], forward[:, 2]))


def test_trajectory_motion_statistics():
    left_turns = right_turns = 0
    for seed in range(3):
        traj = generate_trajectory(np.random.default_rng(seed), 1500)
        poses = traj.poses
        speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        assert speed.min() >= 0.5 and speed.max() <= 1.5, (speed.min(), speed.max())
        assert speed.max() - speed.min() > 0.3  # speed changes
        accel = np.abs(np.diff(speed))
        assert accel.max() < 0.06  # smooth: at most 0.6 m/s^2 change per frame at 10 Hz
        heading = _heading(poses)
        yaw_rate = np.diff(heading)
        assert np.abs(yaw_rate).max() < np.deg2rad(6)
        # Segment turns: runs where the yaw rate exceeds 0.3 deg/frame.
        turning = np.abs(yaw_rate) > np.deg2rad(0.3)
        edges = np.flatnonzero(np.diff(np.r_[0, turning.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            change = np.rad2deg(heading[b] - heading[a])
            assert abs(change) <= 92.0, f"seed {seed}: a turn of {change:.1f} deg"
            left_turns += change < -30
            right_turns += change > 30
        assert np.ptp(heading) > np.deg2rad(45)  # the sequence does turn
        assert np.ptp(np.rad2deg(heading)) <= 185  # never folds back on itself
        # Height follows gentle slopes; pitch and roll stay small.
        forward = poses[:, :3, 2]
        pitch = np.rad2deg(np.arcsin(-forward[:, 1]))
        assert np.abs(pitch).max() < 4.0
        assert np.ptp(poses[:, 1, 3]) > 0.5  # not a flat world
    assert left_turns >= 1 and right_turns >= 1


def test_hard_case_schedule_is_smooth_and_leaves_normal_frames():
    cond, sections = plan_conditions(np.random.default_rng(0), 400, True, True, True, True, 0.15)
    assert sorted(k for k, _, _ in sections) == ["low_light", "overexposed", "repetitive"]
    log_gain = np.log(cond.gain)
    assert log_gain.max() > np.log(2.5) and log_gain.min() < np.log(0.2)
    assert np.abs(np.diff(log_gain)).max() < 0.3  # exposure ramps, no jumps
    labels = [cond.section_of(i) for i in range(400)]
    assert labels.count("normal") > 200
    normal, _ = plan_conditions(np.random.default_rng(0), 400, False, True, True, True, 0.15)
    assert np.all(normal.gain == 1) and not normal.repetitive.any()


def test_hard_sections_render_as_intended():
    cfg = SyntheticConfig(height=64, width=192, num_train=2, num_val=0, num_test=0, frames=(60, 60),
                          hard_fraction=0.3, workers=1)
    seq = build_sequence_renderer(cfg, 1)  # odd training sequences are hard by default
    assert not build_sequence_renderer(cfg, 0).plan.sections
    sections = {k: (s, n) for k, s, n in seq.plan.sections}
    normal_img, _ = seq.render(0)
    s, n = sections["overexposed"]
    bright, _ = seq.render(s + n // 2)
    assert (bright == 255).any(-1).mean() > 0.3 > (normal_img == 255).any(-1).mean()
    s, n = sections["low_light"]
    dark_a, _ = seq.render(s + n // 2)
    assert dark_a.mean() < 0.5 * normal_img.mean()
    # Sensor noise differs frame to frame: the same frame re-rendered is identical, its noise is not smooth.
    dark_b, _ = seq.render(s + n // 2)
    assert np.array_equal(dark_a, dark_b)
    s, n = sections["repetitive"]
    boxes = seq.scene.boxes
    lo, hi = seq.plan.conditions.repetitive_ranges[0]
    s_box, _, _ = seq.scene.road.road_coords(boxes.center[:, 0].astype(np.float32), boxes.center[:, 2].astype(np.float32))
    clones = (boxes.kind == 0) & (s_box > lo + 15) & (s_box < hi - 15)
    assert clones.sum() >= 2
    for field in (boxes.seed, boxes.half[:, 2], boxes.style, boxes.window_spacing):
        per_side = [field[clones & (boxes.road_side == side)] for side in (1.0, -1.0)]
        assert all(len(np.unique(f, axis=0)) <= 1 for f in per_side)


def test_bad_config_values_raise_clear_errors():
    with pytest.raises(ValueError, match="num_train=-1"):
        SyntheticConfig(num_train=-1)
    with pytest.raises(ValueError, match="frames"):
        SyntheticConfig(frames=(10, 5))
    with pytest.raises(ValueError, match="supersample"):
        SyntheticConfig(supersample=0)
    with pytest.raises(ValueError, match="version"):
        SyntheticConfig(version=-7)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        SyntheticConfig(height=100, width=320)
    assert any("divisible by 32" in str(w.message) for w in caught)


def test_cli_parses_overrides_and_rejects_unknown_keys(tmp_path, capsys):
    cfg, out, force, progress = parse_args([f"out={tmp_path}", "height=64", "width=192", "frames=[4,5]", "seed=9"])
    assert (cfg.height, cfg.width, cfg.frames, cfg.seed, out, force, progress) == (64, 192, (4, 5), 9, tmp_path, False, True)
    with pytest.raises(ValueError, match="colour_depth"):
        parse_args([f"out={tmp_path}", "colour_depth=3"])
    with pytest.raises(ValueError, match="height"):
        parse_args([f"out={tmp_path}", "height=big"])
    with pytest.raises(ValueError, match="out=DIR"):
        parse_args(["height=64"])
    repo = Path(__file__).resolve().parents[1]
    paper, _, _, _ = parse_args([f"out={tmp_path}", f"config={repo / 'conf/data/synthetic_generator/paper.yaml'}"])
    assert (paper.height, paper.width) == (192, 640)
    default, _, _, _ = parse_args([f"out={tmp_path}", f"config={repo / 'conf/data/synthetic_generator/default.yaml'}"])
    assert default == SyntheticConfig()
    with pytest.raises(SystemExit) as exited:
        cli_main([f"out={tmp_path}", "num_train=-2"])
    assert exited.value.code == 2
    assert capsys.readouterr().err.strip().splitlines() == ["error: SyntheticConfig.num_train=-2: expected a count >= 0"]


def test_ground_hits_lie_on_the_terrain_and_kerb_levels():
    """Every ray-cast ground hit satisfies the height field (road level or sidewalk level) to 1 mm."""
    from fusionvo.data.synthetic.render import KERB, ROAD_SURFACE, SIDEWALK, intersect_ground, world_rays

    cfg = SyntheticConfig(height=64, width=192, num_train=2, num_val=0, num_test=0, frames=(40, 40), workers=1)
    seq = build_sequence_renderer(cfg, 0)
    terrain, kerb = seq.scene.road.terrain, seq.scene.road.kerb_height
    for frame in (0, 39):
        rays = world_rays(seq.renderer.camera_dirs, seq.plan.trajectory.poses[frame])
        t, surface = intersect_ground(seq.scene, rays, cfg.max_distance)
        hit = np.isfinite(t)
        assert 0.3 < hit.mean() < 0.8 and t[hit].max() <= cfg.max_distance
        ox, oy, oz = rays.origin
        th, kind = t[hit], surface[hit]
        x, y, z = ox + th * rays.dx[hit], oy + th * rays.dy[hit], oz + th * rays.dz[hit]
        above_road = -y - terrain.height(x, z)  # height above the road surface
        np.testing.assert_allclose(above_road[kind == ROAD_SURFACE], 0.0, atol=1e-3)
        np.testing.assert_allclose(above_road[kind == SIDEWALK], kerb, atol=1e-3)
        on_kerb = above_road[kind == KERB]
        assert np.all((on_kerb > -1e-3) & (on_kerb < kerb + 1e-3))
