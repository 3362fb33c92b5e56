"""Trajectory chaining, KITTI pose files (both line formats, every malformed input) and method folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import DATA
from fusionvo.trajectory import (
    chain_relative_poses,
    find_sequence_files,
    invert_affine,
    load_kitti_poses,
    load_method_folders,
    relative_poses,
    save_kitti_poses,
    sequence_name,
)

KITTI = DATA / "kitti_odometry"


def random_motions(n: int, seed: int = 0) -> np.ndarray:
    """``(n, 4, 4)`` random rigid motions (rotations from QR of Gaussian matrices)."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    M = np.tile(np.eye(4), (n, 1, 1))
    M[:, :3, :3] = q
    M[:, :3, 3] = rng.normal(0.0, 2.0, (n, 3))
    return M


@pytest.mark.parametrize("n", [0, 1, 2, 7, 8, 300])
def test_chain_equals_sequential_product_and_round_trips(n: int) -> None:
    M = random_motions(n)
    P = chain_relative_poses(M)
    assert P.shape == (n + 1, 4, 4)
    expected = [np.eye(4)]
    for m in M:
        expected.append(expected[-1] @ m)
    np.testing.assert_allclose(P, np.array(expected), atol=1e-9)
    if n:
        np.testing.assert_allclose(relative_poses(P), M, atol=1e-9)


def test_unchain_then_chain_reproduces_kitti_ground_truth() -> None:
    gt, _ = load_kitti_poses(KITTI / "poses" / "04.txt")
    rebuilt = chain_relative_poses(relative_poses(gt))
    np.testing.assert_allclose(rebuilt, np.linalg.inv(gt[0]) @ gt, atol=1e-8)


def test_invert_affine_is_exact_for_non_rigid_blocks() -> None:
    T = random_motions(50, seed=1)
    T[:, :3, :3] *= np.random.default_rng(2).uniform(0.5, 3.0, (50, 1, 1))  # Sim(3)
    T[:, 0, 1] += 1e-3  # not orthonormal either (poses written with few decimals)
    np.testing.assert_allclose(invert_affine(T), np.linalg.inv(T), atol=1e-10)
    singular = np.eye(4)
    singular[2, 2] = 0.0
    with pytest.raises(ValueError, match="singular"):
        invert_affine(singular)


def test_save_load_round_trip_both_formats(tmp_path: Path) -> None:
    P = chain_relative_poses(random_motions(19, seed=3))  # 20 poses
    save_kitti_poses(tmp_path / "a" / "09.txt", P)
    loaded, ids = load_kitti_poses(tmp_path / "a" / "09.txt")
    assert ids is None
    np.testing.assert_allclose(loaded, P, rtol=1e-9, atol=1e-12)
    assert len((tmp_path / "a" / "09.txt").read_text().splitlines()[0].split()) == 12

    frames = np.array([3, 4, 5, 9, 10, 11, 12, 13, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41])
    save_kitti_poses(tmp_path / "b.txt", P, frame_ids=frames)
    loaded, ids = load_kitti_poses(tmp_path / "b.txt")
    np.testing.assert_array_equal(ids, frames)
    np.testing.assert_allclose(loaded, P, rtol=1e-9, atol=1e-12)
    assert (tmp_path / "b.txt").read_text().split()[0] == "3"
    with pytest.raises(ValueError, match=r"frame_ids: expected shape \(21,\)"):
        save_kitti_poses(tmp_path / "c.txt", chain_relative_poses(random_motions(20)), frame_ids=frames)


def test_loads_kitti_ground_truth() -> None:
    gt, ids = load_kitti_poses(KITTI / "poses" / "09.txt")
    assert ids is None and gt.shape == (1591, 4, 4)
    np.testing.assert_allclose(gt[:, 3], np.tile([0, 0, 0, 1.0], (1591, 1)))
    first = [float(x) for x in (KITTI / "poses" / "09.txt").read_text().splitlines()[1].split()]
    np.testing.assert_array_equal(gt[1, :3].ravel(), first)


GOOD = " ".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (f"{GOOD}\n{GOOD} 5\n", r"bad\.txt:2: has 13 numbers, expected 12 like line 1"),
        (f"{GOOD}\n{GOOD}\n1 2 3\n", r"bad\.txt:3: has 3 numbers, expected 12"),
        ("1 2 3\n", r"bad\.txt:1: has 3 numbers, expected 12 \(3x4 pose\) or 13"),
        (f"{GOOD}\n{GOOD.replace('0', 'abc', 1)}\n", r"bad\.txt:2: 'abc' is not a number"),
        (f"{GOOD}\n{GOOD.replace('1', 'nan', 1)}\n", r"bad\.txt:2: contains a non-finite value"),
        (f"{GOOD}\n\n{GOOD}\n", r"bad\.txt:2: has 0 numbers"),
        (f"0 {GOOD}\n1.5 {GOOD}\n", r"bad\.txt:2: frame index 1\.5 is not a non-negative integer"),
        (f"0 {GOOD}\n-1 {GOOD}\n", r"bad\.txt:2: frame index -1 is not a non-negative integer"),
        (f"4 {GOOD}\n7 {GOOD}\n4 {GOOD}\n", r"bad\.txt:3: frame index 4 appears more than once"),
        ("\n\n", r"bad\.txt: empty pose file"),
    ],
)
def test_malformed_pose_files_name_file_and_line(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(content)
    with pytest.raises(ValueError, match=message):
        load_kitti_poses(path)


def test_missing_pose_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"pose file .*nope\.txt does not exist"):
        load_kitti_poses(tmp_path / "nope.txt")


def test_trailing_blank_lines_and_crlf_are_accepted(tmp_path: Path) -> None:
    path = tmp_path / "ok.txt"
    path.write_text(f"{GOOD}\r\n{GOOD}\r\n\n\n")
    poses, ids = load_kitti_poses(path)
    assert poses.shape == (2, 4, 4) and ids is None


def test_sequence_names() -> None:
    assert [sequence_name(s) for s in (9, "9", "09", 10, "10", " 3 ")] == ["09", "09", "09", "10", "10", "03"]
    for bad in ("nine", -1, 1.5, True, "0x1"):
        with pytest.raises(ValueError, match="expected an integer or a string of digits"):
            sequence_name(bad)


def test_method_folders(tmp_path: Path) -> None:
    P = chain_relative_poses(random_motions(5))
    save_kitti_poses(tmp_path / "ours" / "09.txt", P)
    save_kitti_poses(tmp_path / "ours" / "10.txt", P[:3])
    save_kitti_poses(tmp_path / "orb" / "9.txt", P[1:], frame_ids=np.arange(1, 6))
    (tmp_path / "ours" / "notes.txt").write_text("not a sequence")
    (tmp_path / "empty").mkdir()
    methods = load_method_folders(tmp_path)
    assert list(methods) == ["orb", "ours"]
    assert sorted(methods["ours"]) == ["09", "10"]
    assert methods["ours"]["10"][0].shape == (3, 4, 4) and methods["ours"]["10"][1] is None
    np.testing.assert_array_equal(methods["orb"]["09"][1], np.arange(1, 6))

    save_kitti_poses(tmp_path / "orb" / "09.txt", P)
    with pytest.raises(ValueError, match="both 09.txt and 9.txt hold sequence 09"):
        find_sequence_files(tmp_path / "orb")
    with pytest.raises(ValueError, match="no sub-folder holds a pose file"):
        load_method_folders(tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_method_folders(tmp_path / "missing")
