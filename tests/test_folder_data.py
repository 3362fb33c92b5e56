"""data=folder: a video or image folder prepared into a KITTI-layout cache, odometry over it, its
bad-input lines, the intrinsics scaling, the frame-rate subsampling and a training run without poses."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from conftest import TINY_SIZE, compose_train, tiny_train_overrides
from fusionvo.data.folder import FolderDataModule, FolderSource, prepare_folder, read_fingerprint
from fusionvo.data.kitti import read_calib_p2
from fusionvo.trajectory import load_kitti_poses, load_tum_poses

H, W = TINY_SIZE
SEQ = "04"  # the tiny set's test sequence: 8 frames at 64x192


def tiny_frames(root: Path, seq: str = SEQ) -> list[np.ndarray]:
    """The BGR frames of a KITTI-layout sequence."""
    paths = sorted((root / "sequences" / seq / "image_2").glob("*.png"))
    return [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in paths]


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> Path:
    """A lossless FFV1 video (decodes to exactly these frames with the OpenCV installed here)."""
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (width, height))
    assert writer.isOpened(), f"OpenCV cannot write FFV1 into {path.suffix}"
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def write_images(folder: Path, frames: list[np.ndarray], names: str = "img{:d}.png") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(frames):
        cv2.imwrite(str(folder / names.format(i)), frame)
    return folder


def numbered_frames(n: int, size: tuple[int, int] = (32, 48)) -> list[np.ndarray]:
    """Frames whose content names them: frame i is the flat colour (i, 2i, 3i) mod 256 with noise."""
    rng = np.random.default_rng(0)
    base = rng.integers(0, 40, (*size, 3), dtype=np.uint8)
    return [(base + np.array([i, 2 * i, 3 * i], dtype=np.uint8)).astype(np.uint8) for i in range(n)]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh, untrained rgb model at the tiny size (the comparisons are reader against reader)."""
    from fusionvo.checkpoint import build_checkpoint_meta, save_model_checkpoint
    from fusionvo.models import DepthNet, build_pose_net

    torch.manual_seed(0)
    meta = build_checkpoint_meta("rgb", {}, image_size=[H, W])
    path = tmp_path_factory.mktemp("folder_ckpt") / "checkpoints" / "best.ckpt"
    return save_model_checkpoint(path, DepthNet().eval(), build_pose_net("rgb", height=H, width=W).eval(), meta)


# ------------------------------------------------------------------------- reader against reader


def test_a_video_gives_the_trajectory_of_the_kitti_layout_reader(tiny_dataset: Path, checkpoint: Path,
                                                                  tmp_path: Path) -> None:
    from fusionvo.odometry import run_odometry

    frames = tiny_frames(tiny_dataset)
    video = write_video(tmp_path / "drive.mkv", frames, fps=10.0)
    calib = tiny_dataset / "sequences" / SEQ / "calib.txt"
    kitti = run_odometry(checkpoint, tiny_dataset, [SEQ], out_dir=tmp_path / "kitti", batch_size=3, progress=False)
    folder = {"source": str(video), "intrinsics": {"calib": str(calib)}, "cache_dir": str(tmp_path / "cache")}
    own = run_odometry(checkpoint, None, [0], out_dir=tmp_path / "own", batch_size=3, progress=False, folder=folder)

    (expected,), (got,) = kitti["results"], own["results"]
    assert got.seq == "00" and len(got.poses) == len(frames)
    np.testing.assert_allclose(got.poses, expected.poses, atol=1e-5)
    assert np.abs(expected.poses[-1] - np.eye(4)).max() > 1e-3  # the nets do move: the match is not I == I

    # the cache holds the frames bit for bit and the calibration unchanged (no resize at 64x192)
    (root,) = (tmp_path / "cache").iterdir()
    cached = tiny_frames(root, "00")
    assert all(np.array_equal(a, b) for a, b in zip(cached, frames, strict=True))
    np.testing.assert_allclose(read_calib_p2(root / "sequences" / "00" / "calib.txt"), read_calib_p2(calib), atol=1e-9)
    assert read_fingerprint(root) is not None and json.loads((root / "source.json").read_text())["kind"] == "video"

    # outputs: KITTI and TUM trajectories, the top-down plot (ground truth where the layout has it)
    out = tmp_path / "own"
    stamps, tum = load_tum_poses(out / "00_tum.txt")
    np.testing.assert_allclose(stamps, np.arange(len(frames)) / 10.0, atol=1e-3)  # the video's own (ms)
    np.testing.assert_allclose(tum, load_kitti_poses(out / "00.txt")[0], atol=1e-6)
    assert (out / "00_topdown.png").stat().st_size > 0 and (tmp_path / "kitti" / f"{SEQ}_topdown.png").is_file()
    assert own["metrics"] == {} and kitti["metrics"]  # no ground truth given for the video

    # an oracle-depth checkpoint needs the true depth, which a video does not have
    from fusionvo.checkpoint import load_model_checkpoint, save_model_checkpoint

    depth_net, pose_net, meta = load_model_checkpoint(checkpoint)
    oracle = save_model_checkpoint(tmp_path / "oracle.ckpt", depth_net, pose_net, {**meta, "depth_source": "ground_truth"})
    with pytest.raises(ValueError, match="a video or image folder has no true depth to feed it"):
        run_odometry(oracle, None, [0], out_dir=tmp_path / "o", progress=False, folder=folder)


# ------------------------------------------------------------------------------------ bad input


def test_an_unreadable_video_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from fusionvo.utils.cli import run_job

    broken = tmp_path / "broken.mkv"
    broken.write_bytes(b"not a video" * 100)
    with pytest.raises(ValueError, match=r"broken\.mkv: OpenCV cannot read this file as a video"):
        FolderSource.from_config(broken, {"fov_deg": 90})
    with pytest.raises(SystemExit) as exit_info:  # what the entry points print
        run_job(lambda: FolderSource.from_config(broken, {"fov_deg": 90}), prog="fusionvo.odometry")
    assert exit_info.value.code == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "broken.mkv" in lines[0]


def test_a_folder_with_fewer_than_three_images_is_refused(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "two", numbered_frames(2))
    with pytest.raises(ValueError, match=r"two: 2 image\(s\).*expected at least 3"):
        FolderSource.from_config(folder, {"fov_deg": 90})


def test_images_of_mixed_sizes_are_refused_naming_the_file(tmp_path: Path) -> None:
    frames = numbered_frames(4)
    frames[2] = cv2.resize(frames[2], (64, 32))
    source = FolderSource.from_config(write_images(tmp_path / "mixed", frames), {"fov_deg": 90})
    with pytest.raises(ValueError, match=r"img2\.png: 64×32 but .*img0\.png is 48×32; every frame"):
        prepare_folder(source, (32, 32), tmp_path / "cache")
    assert not list((tmp_path / "cache").glob("*/fingerprint.txt"))  # nothing half-made stays


def test_missing_intrinsics_name_the_three_keys(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "images", numbered_frames(3))
    with pytest.raises(ValueError, match=r"data.intrinsics: no intrinsics given; set data.intrinsics.fx/fy/cx/cy.*"
                                         r"data.intrinsics.calib.*data.intrinsics.fov_deg"):
        FolderSource.from_config(folder, {"fx": None, "fy": None, "cx": None, "cy": None, "calib": None,
                                          "fov_deg": None})
    with pytest.raises(ValueError, match=r"fx, fy, cx and cy go together; cy not given"):
        FolderSource.from_config(folder, {"fx": 100, "fy": 100, "cx": 50})
    with pytest.raises(ValueError, match=r"calib and fov_deg are given; expected one"):
        FolderSource.from_config(folder, {"calib": str(tmp_path), "fov_deg": 90})


def test_an_intrinsics_file_without_p2_is_refused(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "images", numbered_frames(3))
    calib = tmp_path / "calib.txt"
    calib.write_text("P0: " + " ".join(["1"] * 12) + "\n")
    with pytest.raises(ValueError, match=r"data.intrinsics.calib: .*calib\.txt: no 'P2:' row"):
        FolderSource.from_config(folder, {"calib": str(calib)})


# ------------------------------------------------------------------------ intrinsics, frame rate


def test_intrinsics_are_scaled_to_the_stored_frames(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "images", numbered_frames(3, size=(128, 256)))

    def stored_K(intrinsics: dict, size: tuple[int, int], crop: bool = False) -> np.ndarray:
        source = FolderSource.from_config(folder, intrinsics, crop=crop)
        root = prepare_folder(source, size, tmp_path / "cache")
        assert cv2.imread(str(root / "sequences" / "00" / "image_2" / "000000.png")).shape[:2] == size
        return read_calib_p2(root / "sequences" / "00" / "calib.txt")[:, :3]

    # 256x128 -> 128x64 halves: f -> f / 2, c -> (c + 0.5) / 2 - 0.5 (pixel centres)
    K = stored_K({"fx": 200.0, "fy": 180.0, "cx": 127.5, "cy": 63.5}, (64, 128))
    np.testing.assert_allclose(K, [[100.0, 0, 63.5], [0, 90.0, 31.5], [0, 0, 1]], atol=1e-9)
    # fov 90 deg over 256 px: fx = 128 at the source, the principal point at the centre
    np.testing.assert_allclose(stored_K({"fov_deg": 90.0}, (64, 128)), [[64.0, 0, 63.5], [0, 64.0, 31.5], [0, 0, 1]],
                               atol=1e-9)
    # crop to a square first: the centre 128x128 (cx shifts by 64), then halved
    np.testing.assert_allclose(stored_K({"fov_deg": 90.0}, (64, 64), crop=True),
                               [[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]], atol=1e-9)


def test_fps_keeps_every_kth_frame_with_timestamps_in_seconds(tmp_path: Path) -> None:
    frames = numbered_frames(10)
    video = write_video(tmp_path / "thirty.avi", frames, fps=30.0)
    images = write_images(tmp_path / "thirty", frames)
    for source in (FolderSource.from_config(video, {"fov_deg": 60}, fps=10),
                   FolderSource.from_config(images, {"fov_deg": 60}, fps=10, source_fps=30)):
        root = prepare_folder(source, (32, 48), tmp_path / "cache")
        record = json.loads((root / "source.json").read_text())
        assert record["frames"] == [0, 3, 6, 9] and record["step"] == 3 and record["source_frames"] == 10
        times = np.loadtxt(root / "sequences" / "00" / "times.txt")
        np.testing.assert_allclose(times, [0.0, 0.1, 0.2, 0.3], atol=1e-9)
        for k, index in enumerate(record["frames"]):
            stored = cv2.imread(str(root / "sequences" / "00" / "image_2" / f"{k:06d}.png"))
            assert np.array_equal(stored, frames[index])
    with pytest.raises(ValueError, match=r"data.fps=10 on an image folder needs data.source_fps"):
        FolderSource.from_config(images, {"fov_deg": 60}, fps=10)


# ------------------------------------------------------------------------------------- training


def test_training_without_ground_truth_selects_on_the_photometric_loss(tiny_dataset: Path, tmp_path: Path) -> None:
    from fusionvo.train import train

    images = write_images(tmp_path / "frames", tiny_frames(tiny_dataset, "00"), names="{:04d}.jpg")
    overrides = [o for o in tiny_train_overrides(tiny_dataset) if not o.startswith(("data.root=", "data.synthetic="))]
    overrides += [
        "data=folder", f"data.source={images}", "data.intrinsics.fov_deg=80", f"data.cache_dir={tmp_path / 'cache'}",
        "data.val_fraction=0.25", "data.width=64", "data.crop=true", "fusion=rgb", "callbacks.last_checkpoint=null",
        "model.select_on=photometric",  # the value of data.select_on, given explicitly
        "test=false",
    ]
    run_dir = tmp_path / "run"
    cfg = compose_train(overrides, run_dir=run_dir)
    assert cfg.data.select_on == "photometric"
    assert cfg.callbacks.model_checkpoint.monitor == "val/photometric_avg"
    record = train(cfg)

    assert record.train_steps == 2
    assert np.isfinite(record.best_val["average"]["photometric"]) and record.best_val["step"] == 2
    assert record.checkpoint == str(run_dir / "checkpoints" / "best.ckpt") and Path(record.checkpoint).is_file()
    rows = (run_dir / "csv" / "metrics.csv").read_text()
    assert "val/photometric_avg" in rows and "val/t_rel_avg" not in rows


def test_the_datamodule_splits_one_sequence_into_train_and_val(tiny_dataset: Path, tmp_path: Path) -> None:
    images = write_images(tmp_path / "frames", tiny_frames(tiny_dataset, "00"))
    data = FolderDataModule(images, {"fov_deg": 80}, val_fraction=0.25, cache_dir=tmp_path / "cache", height=H,
                            width=W, batch_size=2, num_workers=0, cache_images=True)
    with pytest.raises(FileNotFoundError, match=r"not prepared yet; call prepare_data\(\) first"):
        data.setup("fit")
    data.prepare_data()
    data.setup(None)
    train, val, test = (data._load_split(s)[0] for s in ("train", "val", "test"))
    assert (len(train), len(val), len(test)) == (6, 2, 8) and data.gt_poses("val") == {}
    assert np.array_equal(val.image(0), test.image(6)) and data.sequences("test") == ["00"]
    assert len(data.train_dataset()) == 4 and len(data.eval_dataset("val")) == 1

    # with ground truth (one pose a source frame) each split gets its part of it
    truth = load_kitti_poses(tiny_dataset / "poses" / "00.txt")[0]
    posed = FolderDataModule(images, {"fov_deg": 80}, poses=tiny_dataset / "poses" / "00.txt", val_fraction=0.25,
                             cache_dir=tmp_path / "cache", height=H, width=W, num_workers=0)
    posed.prepare_data()
    assert posed.root != data.root
    np.testing.assert_allclose(posed.gt_poses("val")["00"], truth[6:], atol=1e-8)
    np.testing.assert_allclose(posed.gt_poses("test")["00"], truth, atol=1e-8)
    short = FolderDataModule(images, {"fov_deg": 80}, val_fraction=0.7, cache_dir=tmp_path / "cache", height=H,
                             width=W)
    short.prepare_data()  # the same cache: the split is no part of it
    assert short.root == data.root
    with pytest.raises(ValueError, match=r"data.val_fraction=0.7: 2 of the 8 frames .* left to train on"):
        short.setup("fit")
