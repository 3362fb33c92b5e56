"""KITTI-layout reader, augmentation and LightningDataModule.

Reader and DataModule tests run on a tiny set from the project's synthetic generator; the
bad-input cases corrupt a small hand-written KITTI-layout fixture instead.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import lightning as L
import numpy as np
import pytest
import torch

from fusionvo.data import (
    AugmentConfig,
    KittiOdometryDataModule,
    SnippetSampler,
    apply_color_jitter,
    build_pyramid,
    flip_intrinsics,
    load_sequence,
    read_calib_p2,
    read_png_header,
    scale_intrinsics,
)
from fusionvo.data.augment import sample_augmentation
from fusionvo.data.kitti import read_image
from fusionvo.data.synthetic import SyntheticConfig, dataset_fingerprint, ensure_synthetic_dataset
from fusionvo.geometry import view_synthesis

H, W = 64, 192
NO_AUG = {"color_jitter": False, "flip": False}


# ------------------------------------------------------------------------------------ fixtures
def tiny_synthetic_config(**overrides) -> SyntheticConfig:
    values = dict(height=H, width=W, num_train=2, num_val=1, num_test=1, frames=(8, 10), seed=3,
                  supersample=1, hard_cases=False, workers=1)
    values.update(overrides)
    return SyntheticConfig(**values)


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory) -> Path:
    """A tiny generated set (2 train, 1 val, 1 test sequences of 8–10 frames at 64×192)."""
    return ensure_synthetic_dataset(tiny_synthetic_config(), tmp_path_factory.mktemp("synthetic") / "set")


def smooth_texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    coarse = rng.integers(0, 256, (height // 8 + 1, width // 8 + 1, 3), dtype=np.uint8)
    return cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)


def write_kitti_layout(root: Path, lengths: dict[str, int], size=(H, W), depth=True, poses=True) -> Path:
    """A hand-written KITTI-layout set: random-texture PNGs, calib.txt, poses, 16-bit depth."""
    rng = np.random.default_rng(0)
    height, width = size
    for name, count in lengths.items():
        folder = root / "sequences" / name
        (folder / "image_2").mkdir(parents=True)
        p2 = [0.5 * width, 0, 0.5 * width, 45.0, 0, 0.5 * width, 0.5 * height, 0.0, 0, 0, 1, 0]
        rows = [f"P{i}: " + " ".join(f"{v:.6e}" for v in p2) for i in range(4)]
        (folder / "calib.txt").write_text("\n".join(rows) + "\n")
        for i in range(count):
            cv2.imwrite(str(folder / "image_2" / f"{i:06d}.png"), smooth_texture(rng, height, width))
        if depth:
            (folder / "depth").mkdir()
            for i in range(count):
                metres = rng.uniform(2.0, 50.0, (height, width))
                cv2.imwrite(str(folder / "depth" / f"{i:06d}.png"), (metres * 256).astype(np.uint16))
        if poses:
            (root / "poses").mkdir(exist_ok=True)
            lines = [" ".join(f"{v:.6e}" for v in np.hstack([np.eye(3), [[0], [0], [i]]]).ravel()) for i in range(count)]
            (root / "poses" / f"{name}.txt").write_text("\n".join(lines) + "\n")
    return root


def finished_train_batch(dm: KittiOdometryDataModule) -> dict:
    batch = next(iter(dm.train_dataloader()))
    return dm.on_after_batch_transfer(batch, 0)


# ------------------------------------------------------------------------------- file layout
def test_reads_layout_of_generated_set(synthetic_root: Path) -> None:
    splits = json.loads((synthetic_root / "splits.json").read_text())
    dm = KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=2, num_workers=0)
    dm.setup("fit")
    assert dm.sequences("train") == splits["train"] and dm.sequences("val") == splits["val"]
    assert dm.sequences("test") == splits["test"] and not dm.val_is_test
    for name in splits["train"] + splits["test"]:
        frames = sorted((synthetic_root / "sequences" / name / "image_2").glob("*.png"))
        sequence = load_sequence(synthetic_root, name)
        assert len(sequence) == len(frames) and sequence.image_size == (H, W)
        np.testing.assert_allclose(sequence.K, read_calib_p2(synthetic_root / "sequences" / name / "calib.txt")[:, :3])
        pose_rows = np.loadtxt(synthetic_root / "poses" / f"{name}.txt").reshape(-1, 3, 4)
        np.testing.assert_allclose(dm.gt_poses("test" if name in splits["test"] else "train")[name][:, :3], pose_rows)
        # the reader decodes as RGB: PNGs are stored BGR by cv2
        rgb = cv2.cvtColor(cv2.imread(str(frames[3])), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(dm._readers[name].image(3), rgb)
    depth_png = cv2.imread(str(synthetic_root / "sequences" / splits["test"][0] / "depth" / "000002.png"),
                           cv2.IMREAD_UNCHANGED)
    item = dm.eval_dataset("test")[2]
    np.testing.assert_allclose(item["depth_gt"][0].numpy(), depth_png / 256.0, rtol=1e-6)
    assert item["frames"].shape == (2, 3, H, W) and item["frames"].dtype == torch.float32


# --------------------------------------------------------------------------------- K scaling
def test_scaled_intrinsics_follow_the_resized_image(tmp_path: Path) -> None:
    """A point projected with the scaled K lands on the centroid of its blob in the resized frame."""
    src_h, src_w = 192, 576
    K0 = np.array([[300.0, 0, 281.3], [0, 310.0, 97.6], [0, 0, 1]])
    point = np.array([1.3, -0.4, 6.0])
    u0, v0 = (K0 @ point)[:2] / point[2]
    v, u = np.mgrid[0:src_h, 0:src_w].astype(np.float64)
    blob = 255 * np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2 * 6.0**2))
    path = tmp_path / "blob.png"
    cv2.imwrite(str(path), np.repeat(blob[..., None], 3, axis=2).round().astype(np.uint8))
    for size in [(96, 288), (64, 192), (32, 96)]:
        image = read_image(path, size).astype(np.float64)[..., 0]
        K = scale_intrinsics(K0, (src_h, src_w), size)
        u_expected, v_expected = (K @ point)[:2] / point[2]
        vv, uu = np.mgrid[0 : size[0], 0 : size[1]]
        weights = image / image.sum()
        assert abs((weights * uu).sum() - u_expected) < 0.03, size
        assert abs((weights * vv).sum() - v_expected) < 0.03, size
        # the naive "cx · W/W0" misses the blob by 0.5·(1 − s) px: the test above can tell them apart
        u_naive = K0[0, 0] * size[1] / src_w * point[0] / point[2] + K0[0, 2] * size[1] / src_w
        assert abs((weights * uu).sum() - u_naive) > 0.2, size
    np.testing.assert_allclose(scale_intrinsics(K0, (src_h, src_w), (src_h, src_w)), K0)


def test_datamodule_scales_intrinsics_of_the_calibration(synthetic_root: Path) -> None:
    dm = KittiOdometryDataModule(synthetic_root, height=H, width=W // 2, batch_size=2, num_workers=0)
    K_native = load_sequence(synthetic_root, "00").K
    item = dm.eval_dataset("test")[0]
    expected = scale_intrinsics(K_native, (H, W), (H, W // 2))
    np.testing.assert_allclose(item["K"].numpy(), expected, rtol=1e-6)
    # half the width, the full height: fx and cx halve, fy and cy stay
    assert item["K"][0, 0] == pytest.approx(K_native[0, 0] / 2) and item["K"][1, 1] == pytest.approx(K_native[1, 1])
    assert item["frames"].shape == (2, 3, H, W // 2) and item["depth_gt"].shape == (1, H, W // 2)


# ---------------------------------------------------------------------------- snippet indices
def test_snippets_and_pairs_at_sequence_borders(synthetic_root: Path) -> None:
    dm = KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=2, num_workers=0, augment=NO_AUG)
    train = dm.train_dataset()
    lengths = {name: len(load_sequence(synthetic_root, name)) for name in dm.sequences("train")}
    assert len(train) == sum(n - 2 for n in lengths.values())
    for seq_id, name in enumerate(dm.sequences("train")):
        keys = [i for i, (r, _) in enumerate(train.items) if r == seq_id]
        first, last = train[keys[0]], train[keys[-1]]
        assert (first["seq"], first["seq_id"], first["index"]) == (name, seq_id, 1)
        assert (last["seq"], last["index"]) == (name, lengths[name] - 2)
        reader = dm._readers[name]
        for item, t in ((first, 1), (last, lengths[name] - 2)):
            expected = np.stack([reader.image(t - 1), reader.image(t), reader.image(t + 1)])
            np.testing.assert_allclose(item["frames"].permute(0, 2, 3, 1).numpy() * 255, expected, atol=1e-3)
    val = dm.eval_dataset("val")
    n_val = len(load_sequence(synthetic_root, dm.sequences("val")[0]))
    assert [val[i]["index"] for i in range(len(val))] == list(range(n_val - 1))
    reader = dm._readers[dm.sequences("val")[0]]
    last = val[len(val) - 1]
    np.testing.assert_allclose(last["frames"][1].permute(1, 2, 0).numpy() * 255, reader.image(n_val - 1), atol=1e-3)


# ------------------------------------------------------------------------------- augmentation
def test_jitter_touches_the_network_input_only(synthetic_root: Path) -> None:
    augment = {"color_jitter": True, "jitter_prob": 1.0, "flip": False}
    dm = KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=4, num_workers=0, augment=augment)
    batch = finished_train_batch(dm)
    plain = KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=4, num_workers=0, augment=NO_AUG)
    data = plain.train_dataset()
    expected = torch.stack([data[k]["frames"] for k in _keys_of(batch, data)])
    torch.testing.assert_close(batch["frames"], expected)  # the loss sees un-augmented frames
    assert batch["frames_aug"].shape == batch["frames"].shape
    assert ((batch["frames_aug"] - batch["frames"]).abs().amax(dim=(1, 2, 3, 4)) > 0.02).all()
    # one parameter set per snippet: redoing each frame alone with its snippet's parameters matches
    for b in range(4):
        for f in range(3):
            alone = apply_color_jitter(batch["frames"][b : b + 1, f : f + 1], batch["color_jitter"][b : b + 1],
                                       batch["jitter_order"][b : b + 1])
            torch.testing.assert_close(alone[0, 0], batch["frames_aug"][b, f])


def _keys_of(batch: dict, dataset) -> list[int]:
    lookup = {(dataset.readers[r].sequence.name, t): i for i, (r, t) in enumerate(dataset.items)}
    return [lookup[(s, int(t))] for s, t in zip(batch["seq"], batch["index"])]


def test_brightness_jitter_is_one_factor_for_the_three_frames() -> None:
    frames = torch.rand(2, 3, 3, 32, 32) * 0.5  # no clipping at factor <= 1.2
    jitter = torch.tensor([[1.17, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 0.0]])
    out = apply_color_jitter(frames, jitter, torch.tensor([[0, 1, 2, 3], [3, 2, 1, 0]]))
    torch.testing.assert_close(out[0] / frames[0], torch.full_like(frames[0], 1.17))
    torch.testing.assert_close(out[1], frames[1])  # identity parameters: untouched


def test_augmentation_draws_are_seeded_and_have_the_configured_rates() -> None:
    cfg = AugmentConfig()
    draws = [sample_augmentation(cfg, seed=0, epoch=0, index=i) for i in range(400)]
    assert 0.4 < np.mean([d.flip for d in draws]) < 0.6
    assert 0.4 < np.mean([d.jitter != (1.0, 1.0, 1.0, 0.0) for d in draws]) < 0.6
    fired = np.array([d.jitter for d in draws if d.jitter != (1.0, 1.0, 1.0, 0.0)])
    assert fired[:, :3].min() >= 0.8 and fired[:, :3].max() <= 1.2 and np.abs(fired[:, 3]).max() <= 0.1
    assert sample_augmentation(cfg, 0, 0, 7) == draws[7]
    assert [sample_augmentation(cfg, 0, 1, i) for i in range(20)] != draws[:20]
    assert [sample_augmentation(cfg, 1, 0, i) for i in range(20)] != draws[:20]
    off = AugmentConfig(color_jitter=False, flip=False)
    assert all(not d.flip and d.jitter == (1.0, 1.0, 1.0, 0.0) for d in
               (sample_augmentation(off, 0, 0, i) for i in range(50)))
    with pytest.raises(ValueError, match="jitter_prob"):
        AugmentConfig(jitter_prob=1.5)
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['flip_p'\]"):
        AugmentConfig.from_mapping({"flip_p": 0.5})


# ------------------------------------------------------------------------------------- flip
def _photometric_error(dm: KittiOdometryDataModule, name: str, t: int, flip: bool, cx_shift: float = 0.0) -> float:
    """Mean |I_t − warp(I_{t+1})| with GT depth and pose; the flip mirrors the scene (X ↦ −X)."""
    reader = dm._readers[name]
    target, source, depth = reader.image(t), reader.image(t + 1), reader.depth(t)
    poses = reader.sequence.poses
    T = np.linalg.inv(poses[t + 1]) @ poses[t]  # T_target→source for camera-to-world P
    K = reader.K.copy()
    if flip:
        target, source, depth = target[:, ::-1], source[:, ::-1], depth[:, ::-1]
        S = np.diag([-1.0, 1.0, 1.0, 1.0])
        T, K = S @ T @ S, flip_intrinsics(K, W)
    K[0, 2] += cx_shift

    def tensor(a: np.ndarray) -> torch.Tensor:
        a = np.ascontiguousarray(a, dtype=np.float32)
        return torch.from_numpy(a if a.ndim == 3 else a[..., None]).permute(2, 0, 1)[None]

    warp = view_synthesis(tensor(source) / 255, tensor(depth), torch.tensor(T, dtype=torch.float32)[None],
                          torch.from_numpy(K)[None])
    mask = warp.valid & (tensor(depth) > 0)
    return float(((warp.warped - tensor(target) / 255).abs().mean(1, keepdim=True))[mask].mean())


def test_flip_mirrors_the_snippet_and_the_principal_point(synthetic_root: Path) -> None:
    flipped = KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=2, num_workers=0,
                                      augment={"color_jitter": False, "flip_prob": 1.0})
    plain = KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=2, num_workers=0, augment=NO_AUG)
    a, b = flipped.train_dataset()[3], plain.train_dataset()[3]
    assert a["flipped"] and not b["flipped"]
    np.testing.assert_array_equal(a["frames"].numpy(), np.flip(b["frames"].numpy(), axis=-1))
    assert a["K"][0, 2] == pytest.approx(W - 1 - b["K"][0, 2]) and a["K"][1, 2] == b["K"][1, 2]
    assert a["K"][0, 0] == b["K"][0, 0]
    # geometric consistency: the mirrored snippet warps with GT depth and mirrored GT pose as well as the
    # original does; keeping the un-mirrored cx (here 3 px off) warps measurably worse
    name = plain.sequences("train")[0]
    errors = {flip: np.mean([_photometric_error(plain, name, t, flip) for t in (2, 4)]) for flip in (False, True)}
    unmirrored_cx = 2 * float(b["K"][0, 2]) - (W - 1)  # shift that puts cx back where it was before the flip
    wrong = np.mean([_photometric_error(plain, name, t, True, cx_shift=unmirrored_cx) for t in (2, 4)])
    assert errors[True] == pytest.approx(errors[False], rel=0.02) and errors[True] < 0.03
    assert abs(unmirrored_cx) > 2 and wrong > 1.05 * errors[True]


def test_flipped_principal_point_is_exact_to_a_fraction_of_a_pixel(tmp_path: Path) -> None:
    """A point's blob in the flipped frame sits where the flipped K projects the mirrored point."""
    root = write_kitti_layout(tmp_path / "kitti", {"00": 3}, depth=False)
    K0 = np.array([[90.0, 0, 71.3], [0, 92.0, 30.6], [0, 0, 1]])
    point = np.array([0.9, 0.2, 4.0])
    u0, v0 = (K0 @ point)[:2] / point[2]
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    blob = (255 * np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2 * 3.0**2))).round().astype(np.uint8)
    for i in range(3):
        cv2.imwrite(str(root / "sequences" / "00" / "image_2" / f"{i:06d}.png"), np.repeat(blob[..., None], 3, 2))
    p2 = np.hstack([K0, np.zeros((3, 1))]).ravel()
    (root / "sequences" / "00" / "calib.txt").write_text("P2: " + " ".join(f"{x:.6e}" for x in p2) + "\n")
    dm = kitti_dm(root, train_sequences=["00"], test_sequences=["00"], augment={"color_jitter": False, "flip_prob": 1.0})
    item = dm.train_dataset()[0]
    image = item["frames"][1, 0].double().numpy()
    weights = image / image.sum()
    mirrored = np.array([-point[0], point[1], point[2]])
    u_expected = (item["K"].double().numpy() @ mirrored)[0] / mirrored[2]
    centroid = (weights * u).sum()
    assert abs(centroid - u_expected) < 0.03
    assert abs(centroid - (W - 1 - u0)) < 0.03 and abs(centroid - (W - u0)) > 0.9  # not cx' = W − cx


# ----------------------------------------------------------------------------------- pyramid
def test_pyramid_is_built_once_per_batch(synthetic_root: Path) -> None:
    dm = KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=2, num_workers=0)
    batch = finished_train_batch(dm)
    assert [tuple(p.shape) for p in batch["pyramid"]] == [(2, 3, 3, H >> s, W >> s) for s in range(4)]
    assert batch["pyramid"][0] is batch["frames"]
    torch.testing.assert_close(batch["pyramid"][1][:, :, :, 3, 5],
                               batch["frames"][:, :, :, 6:8, 10:12].mean(dim=(-2, -1)))
    torch.testing.assert_close(build_pyramid(batch["frames"], 2)[1], batch["pyramid"][1])
    assert set(batch) >= {"frames", "frames_aug", "K", "seq", "seq_id", "index", "pyramid"}
    assert batch["K"].shape == (2, 3, 3) and batch["index"].dtype == torch.long


# --------------------------------------------------------------------------------- bad input
@pytest.fixture
def handmade(tmp_path: Path) -> Path:
    return write_kitti_layout(tmp_path / "kitti", {"00": 6, "01": 5})


def kitti_dm(root: Path, **kwargs) -> KittiOdometryDataModule:
    options = dict(height=H, width=W, batch_size=2, num_workers=0, train_sequences=["00", "01"],
                   val_sequences=[], test_sequences=["01"])
    options.update(kwargs)
    return KittiOdometryDataModule(root, **options)


def test_missing_root_and_sequence_folder(tmp_path: Path, handmade: Path) -> None:
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nowhere")):
        kitti_dm(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match=r"sequences/07: sequence folder not found.*\['00', '01'\]"):
        kitti_dm(handmade, train_sequences=[0, 7]).setup("fit")


def test_missing_calibration_or_p2_row(handmade: Path) -> None:
    calib = handmade / "sequences" / "01" / "calib.txt"
    calib.write_text("P0: " + " ".join(["1.0"] * 12) + "\nTr: " + " ".join(["0.0"] * 12) + "\n")
    with pytest.raises(ValueError, match=f"{calib}: no 'P2:' row"):
        kitti_dm(handmade).setup("fit")
    calib.write_text("P2: 1 2 3\n")
    with pytest.raises(ValueError, match=f"{calib}:1: P2 row has 3 numbers, expected 12"):
        kitti_dm(handmade).setup("fit")
    calib.unlink()
    with pytest.raises(FileNotFoundError, match=f"{calib}: calibration file not found"):
        kitti_dm(handmade).setup("fit")


def test_corrupt_png_is_named_at_read_time_and_when_caching(handmade: Path) -> None:
    frame = handmade / "sequences" / "00" / "image_2" / "000003.png"
    data = frame.read_bytes()
    frame.write_bytes(data[: len(data) // 2])  # header intact, image data truncated
    dm = kitti_dm(handmade, augment=NO_AUG)
    dm.setup("fit")  # headers are fine: the damage shows when decoding
    with pytest.raises(ValueError, match=f"{frame}: cannot decode image"):
        dm.train_dataset()[2]  # snippet (2, 3, 4)
    with pytest.raises(ValueError, match=f"{frame}: cannot decode image"):
        kitti_dm(handmade, cache_images=True).setup("fit")
    frame.write_bytes(b"not a png at all")
    with pytest.raises(ValueError, match=f"{frame}: not a valid PNG file"):
        kitti_dm(handmade).setup("fit")


def test_frames_of_one_sequence_with_different_sizes(handmade: Path) -> None:
    frame = handmade / "sequences" / "01" / "image_2" / "000002.png"
    cv2.imwrite(str(frame), np.zeros((H, W + 32, 3), np.uint8))
    with pytest.raises(ValueError, match=f"{frame}: frame is {W + 32}×{H} but 000000.png .* is {W}×{H}"):
        kitti_dm(handmade).setup("fit")


def test_missing_frame_and_depth_format(handmade: Path) -> None:
    (handmade / "sequences" / "00" / "depth" / "000001.png").unlink()
    depth8 = handmade / "sequences" / "01" / "depth" / "000001.png"
    cv2.imwrite(str(depth8), np.zeros((H, W), np.uint8))
    with pytest.raises(FileNotFoundError, match=r"sequences/00/depth: frame 000001.png is missing"):
        kitti_dm(handmade, train_sequences=["00"]).setup("fit")
    with pytest.raises(ValueError, match=f"{depth8}: depth map is a 8-bit PNG .* expected a 16-bit"):
        kitti_dm(handmade, train_sequences=["01"]).setup("fit")


def test_pose_count_must_match_frame_count(handmade: Path) -> None:
    poses = handmade / "poses" / "01.txt"
    poses.write_text("\n".join(poses.read_text().splitlines()[:-1]) + "\n")
    with pytest.raises(ValueError, match=f"{poses}: 4 poses but 5 frames"):
        kitti_dm(handmade).setup("fit")
    poses.write_text("1 0 0\n")
    with pytest.raises(ValueError, match=f"{poses}:1: has 3 numbers, expected 12"):
        kitti_dm(handmade).setup("fit")


def test_short_sequences_are_skipped_unless_the_split_empties(tmp_path: Path) -> None:
    root = write_kitti_layout(tmp_path / "kitti", {"00": 6, "01": 2, "02": 1})
    dm = kitti_dm(root, train_sequences=["00", "01"], test_sequences=["01", "02"])
    with pytest.warns(UserWarning, match=r"sequences/01 has 2 frame\(s\), fewer than the 3 of one train sample"):
        dm.setup("fit")
    assert dm.sequences("train") == ["00"] and len(dm.train_dataset()) == 4
    with pytest.warns(UserWarning, match=r"sequences/02 has 1 frame\(s\)"):
        assert dm.sequences("test") == ["01"]  # a 2-frame sequence is one (t, t+1) pair
    with pytest.raises(ValueError, match=r"train split is empty: every sequence of \['01', '02'\]"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            kitti_dm(root, train_sequences=["01", "02"]).setup("fit")


def test_bad_settings_fail_in_init(handmade: Path) -> None:
    with pytest.raises(ValueError, match="data.height=100: expected a multiple of 32, at least 64"):
        kitti_dm(handmade, height=100)
    with pytest.raises(ValueError, match="data.test_sequences='09': expected a list"):
        kitti_dm(handmade, test_sequences="09")
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['hue_max'\]"):
        kitti_dm(handmade, augment={"hue_max": 0.1})
    with pytest.raises(ValueError, match="batch_size=0"):
        kitti_dm(handmade, batch_size=0)
    with pytest.raises(ValueError, match=r"train split \['00', '01'\] .* has 7 snippets, fewer than data.batch_size=8"):
        kitti_dm(handmade, batch_size=8).train_dataloader()


def test_kitti_defaults_and_val_is_test(handmade: Path) -> None:
    dm = KittiOdometryDataModule(handmade, height=H, width=W)
    assert dm.split_names("train") == [f"{i:02d}" for i in range(9)] and dm.split_names("test") == ["09", "10"]
    assert dm.split_names("val") == [] and not dm.val_is_test
    assert KittiOdometryDataModule(handmade, val_sequences=[9, 10]).val_is_test
    assert not KittiOdometryDataModule(handmade, val_sequences=["08"]).val_is_test
    assert kitti_dm(handmade).val_dataloader() == []  # no validation sequences: Lightning skips validation
    assert read_png_header(handmade / "sequences" / "00" / "image_2" / "000000.png").width == W


# --------------------------------------------------------------------------------- sampler
def test_sampler_order_is_a_function_of_seed_and_epoch_and_shards_disjointly() -> None:
    data = list(range(23))

    def epoch_keys(sampler: SnippetSampler, epoch: int) -> list[tuple[int, int]]:
        sampler.set_epoch(epoch)
        return list(sampler)

    first = epoch_keys(SnippetSampler(data, seed=5), 0)
    assert sorted(i for i, _ in first) == data and {e for _, e in first} == {0}
    assert first == epoch_keys(SnippetSampler(data, seed=5), 0)
    assert [i for i, _ in epoch_keys(SnippetSampler(data, seed=5), 1)] != [i for i, _ in first]
    assert [i for i, _ in epoch_keys(SnippetSampler(data, seed=6), 0)] != [i for i, _ in first]
    shards = [epoch_keys(SnippetSampler(data, seed=5, num_replicas=2, rank=r), 0) for r in (0, 1)]
    assert len(shards[0]) == len(shards[1]) == 12 and set(i for i, _ in shards[0] + shards[1]) == set(data)
    # resume: the state after 6 consumed samples continues with the 7th; at the end, with the next epoch
    sampler = SnippetSampler(data, seed=5)
    sampler.load_state_dict({"epoch": 0, "consumed": 6})
    assert list(sampler) == first[6:] and sampler.consumed == 6
    sampler.load_state_dict({"epoch": 0, "consumed": 23})
    assert list(sampler) == epoch_keys(SnippetSampler(data, seed=5), 1)


def test_workers_do_not_change_the_batches(synthetic_root: Path) -> None:
    def first_batches(workers: int) -> list[dict]:
        dm = KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=3, num_workers=workers, seed=11)
        loader = dm.train_dataloader()
        return [dm.on_after_batch_transfer(b, 0) for _, b in zip(range(2), loader)]

    serial, parallel = first_batches(0), first_batches(2)
    for a, b in zip(serial, parallel):
        assert a["seq"] == b["seq"] and torch.equal(a["index"], b["index"])
        torch.testing.assert_close(a["frames_aug"], b["frames_aug"])
        torch.testing.assert_close(a["K"], b["K"])


# ------------------------------------------------------------------------- end to end (Lightning)
class RecordingModule(L.LightningModule):
    """A one-conv model that records what the DataModule hands to its steps."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 1, 3, padding=1)
        self.train_seen: list[tuple] = []
        self.val_batches: list[dict] = []

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        assert batch["frames_aug"].shape == batch["frames"].shape and len(batch["pyramid"]) == 4
        self.train_seen.append((tuple(batch["seq"]), tuple(batch["index"].tolist()),
                                tuple(batch["color_jitter"].flatten().tolist()), tuple(batch["flipped"].tolist())))
        pred = self.conv(batch["frames_aug"][:, 1])
        return (pred - batch["pyramid"][0][:, 1].mean(1, keepdim=True)).abs().mean()

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self.val_batches.append({k: v for k, v in batch.items() if k in ("seq", "seq_id", "index", "depth_gt")})

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.05)


def fit(dm: KittiOdometryDataModule, max_steps: int, tmp: Path, ckpt_path: Path | None = None, **trainer_kwargs):
    L.seed_everything(0, workers=True)
    model = RecordingModule()
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=max_steps, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0, default_root_dir=tmp, **trainer_kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lightning's hints about few workers / small logging intervals
        trainer.fit(model, datamodule=dm, ckpt_path=ckpt_path)
    return model


def test_prepare_data_generates_once_then_reuses(tmp_path: Path) -> None:
    cfg = tiny_synthetic_config(num_train=1, num_val=0, num_test=1, frames=(4, 4))
    fields = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()}  # as Hydra passes it
    root = tmp_path / "synthetic_64x192"
    dm = KittiOdometryDataModule(root, height=H, width=W, batch_size=2, num_workers=0, synthetic=fields)
    assert dm.split_names("test") == ["01"] and not dm.val_is_test  # known before generation
    with pytest.raises(FileNotFoundError, match="not generated yet; call prepare_data"):
        dm.setup("fit")
    dm.prepare_data()
    fingerprint = root / "fingerprint.txt"
    assert fingerprint.read_text().strip() == dataset_fingerprint(cfg)
    stamps = {p: p.stat().st_mtime_ns for p in [fingerprint, *root.glob("sequences/*/image_2/*.png")]}
    again = KittiOdometryDataModule(root, height=H, width=W, batch_size=2, num_workers=0, synthetic=fields)
    again.prepare_data()  # same fingerprint: reused, nothing rewritten
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    again.setup("fit")
    assert again.sequences("train") == ["00"] and again.sequences("test") == ["01"] and again.sequences("val") == []
    with pytest.raises(ValueError, match="data.synthetic: .*unexpected keyword"):
        KittiOdometryDataModule(root, synthetic={**fields, "resolution": 3})


def test_fit_validate_and_resume_mid_epoch(synthetic_root: Path, tmp_path: Path) -> None:
    """Lightning sees finished batches; a run resumed mid-epoch replays exactly the unbroken run."""

    def datamodule() -> KittiOdometryDataModule:
        return KittiOdometryDataModule(synthetic_root, height=H, width=W, batch_size=2, num_workers=0)

    per_epoch = len(datamodule().train_dataset()) // 2
    assert per_epoch >= 6
    steps = per_epoch + 3  # crosses an epoch boundary
    ckpts = tmp_path / "ckpt"
    checkpoint = L.pytorch.callbacks.ModelCheckpoint(dirpath=ckpts, every_n_train_steps=3, save_top_k=-1)
    unbroken = fit(datamodule(), steps, tmp_path / "a", callbacks=[checkpoint])
    assert len(unbroken.train_seen) == steps
    epoch0, epoch1 = unbroken.train_seen[:per_epoch], unbroken.train_seen[per_epoch:]
    assert [b[1] for b in epoch1] != [b[1] for b in epoch0[:3]]  # a new order each epoch
    # validation ran over the whole val sequence in order, with depth
    dm = datamodule()
    n_val = len(load_sequence(synthetic_root, dm.sequences("val")[0]))
    indices = torch.cat([b["index"] for b in unbroken.val_batches[: (n_val - 1 + 1) // 2]]).tolist()
    assert indices == list(range(n_val - 1))
    assert unbroken.val_batches[0]["depth_gt"].shape == (2, 1, H, W)

    resumed = fit(datamodule(), steps, tmp_path / "b", ckpt_path=ckpts / "epoch=0-step=3.ckpt")
    assert resumed.train_seen == unbroken.train_seen[3:]
    torch.testing.assert_close(resumed.conv.weight, unbroken.conv.weight)
