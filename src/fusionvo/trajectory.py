"""Camera trajectories: chaining relative motions, KITTI-format pose files, method folders.

Conventions (docs/architecture.md): a trajectory is camera-to-world ``(N, 4, 4)``; the relative
motion ``M_t = P_t^-1 P_{t+1}`` is the pose of camera t+1 in camera t, so ``P_{t+1} = P_t M_t``
and ``P_0 = I``.

KITTI pose files hold one pose a line: the 12 numbers of the 3x4 matrix row-major, or a frame
index followed by those 12 numbers (13 numbers: the variant SLAM systems use to skip frames).
TUM files hold ``timestamp tx ty tz qx qy qz qw`` a line (seconds, the camera position, the unit
quaternion of its rotation, scalar last); ``#`` lines are comments.

This module needs NumPy only (plots live in :mod:`fusionvo.plots`), so the metrics may use it.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

__all__ = [
    "as_homogeneous",
    "chain_relative_poses",
    "invert_affine",
    "relative_transform",
    "relative_poses",
    "rebase",
    "load_kitti_poses",
    "save_kitti_poses",
    "rotation_to_quaternion",
    "quaternion_to_rotation",
    "load_tum_poses",
    "save_tum_poses",
    "sequence_name",
    "find_sequence_files",
    "load_method_folders",
]

_SEQUENCE_FILE = re.compile(r"^(\d+)\.txt$")


def as_homogeneous(poses: np.ndarray, what: str = "poses") -> np.ndarray:
    """Return poses as float64 ``(N, 4, 4)``, accepting ``(N, 4, 4)`` or ``(N, 3, 4)``.

    Args:
        poses: ``(N, 4, 4)`` or ``(N, 3, 4)`` array-like.
        what: name used in the error message.

    Returns:
        ``(N, 4, 4)`` float64 array (a new array; the input is never modified).
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"{what}: expected shape (N, 4, 4) or (N, 3, 4), got {arr.shape}")
    out = np.zeros((arr.shape[0], 4, 4))
    out[:, :3, :] = arr[:, :3, :]
    out[:, 3, 3] = 1.0
    return out


def chain_relative_poses(rel: np.ndarray) -> np.ndarray:
    """Chain relative motions into a camera-to-world trajectory starting at the identity.

    ``P_0 = I`` and ``P_{t+1} = P_t M_t``. Computed as an inclusive prefix product with a
    log-depth (Hillis-Steele) scan: ``ceil(log2 N)`` batched matmuls instead of N small ones.

    Args:
        rel: ``(N-1, 4, 4)`` (or ``(N-1, 3, 4)``) relative motions ``M_t``.

    Returns:
        ``(N, 4, 4)`` float64 trajectory.
    """
    prefix = as_homogeneous(rel, "relative poses")
    step = 1
    while step < len(prefix):
        # After this step prefix[i] = M_{i-2*step+1} ... M_i (clipped at 0); earlier factors go left.
        prefix[step:] = prefix[:-step] @ prefix[step:]
        step *= 2
    return np.concatenate([np.eye(4)[None], prefix], axis=0)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross product of ``(..., 3)`` vectors (np.cross has a large per-call overhead)."""
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0], axis=-1)


def invert_affine(T: np.ndarray) -> np.ndarray:
    """Exact inverse of affine 4x4 transforms (last row ``0 0 0 1``), batched.

    The 3x3 block is inverted by cofactors, so non-orthonormal rotations (poses written with few
    decimals) and Sim(3) transforms are inverted exactly, unlike with a transpose; it is also far
    faster than ``np.linalg.inv`` on many small matrices.

    Args:
        T: ``(..., 4, 4)`` affine transforms.

    Returns:
        ``(..., 4, 4)`` inverses.
    """
    A = T[..., :3, :3]
    r0, r1, r2 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
    cof = np.stack([_cross(r1, r2), _cross(r2, r0), _cross(r0, r1)], axis=-1)  # adj(A) as columns
    det = np.sum(r0 * cof[..., :, 0], axis=-1)
    if not np.all(np.abs(det) > 0.0):
        raise ValueError("cannot invert a pose whose 3x3 block is singular")
    inv_A = cof / det[..., None, None]
    out = np.zeros(T.shape)
    out[..., :3, :3] = inv_A
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", inv_A, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def relative_transform(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A^-1 B`` for batched affine 4x4 transforms (e.g. the pose of camera B in camera A).

    Args:
        A: ``(..., 4, 4)``; B: ``(..., 4, 4)`` (broadcastable).

    Returns:
        ``(..., 4, 4)``.
    """
    return invert_affine(A) @ B


def rebase(poses: np.ndarray, at: int = 0) -> np.ndarray:
    """Camera-to-world poses ``(N, 4, 4)`` expressed relative to ``poses[at]`` (the frame the odometry
    metrics align from): the one re-basing of every trajectory figure and metric."""
    return invert_affine(poses[at]) @ poses


def relative_poses(poses: np.ndarray) -> np.ndarray:
    """Relative motions ``M_t = P_t^-1 P_{t+1}`` of a trajectory (inverse of chaining).

    Args:
        poses: ``(N, 4, 4)`` (or ``(N, 3, 4)``) camera-to-world poses.

    Returns:
        ``(N-1, 4, 4)`` float64 relative motions.
    """
    P = as_homogeneous(poses)
    return relative_transform(P[:-1], P[1:])


def _malformed(path: Path, line_no: int, why: str) -> ValueError:
    return ValueError(f"{path}:{line_no}: {why}")


def _parse_strictly(path: Path, lines: list[str]) -> np.ndarray:
    """Slow line-by-line parse to ``(N, 12|13)`` that names the first malformed line."""
    rows = [line.split() for line in lines]
    width = len(rows[0])
    if width not in (12, 13):
        raise _malformed(
            path, 1, f"has {width} numbers, expected 12 (3x4 pose) or 13 (frame index + 3x4 pose)"
        )
    values = np.empty((len(rows), width))
    for line_no, row in enumerate(rows, start=1):
        if len(row) != width:
            raise _malformed(path, line_no, f"has {len(row)} numbers, expected {width} like line 1")
        for col, token in enumerate(row):
            try:
                values[line_no - 1, col] = float(token)
            except ValueError:
                raise _malformed(path, line_no, f"{token!r} is not a number") from None
        if not np.isfinite(values[line_no - 1]).all():
            raise _malformed(path, line_no, "contains a non-finite value (nan or inf)")
    return values


def _parse_pose_table(path: Path, text: str) -> np.ndarray:
    """Parse pose-file text to float64 ``(N, 12|13)``: NumPy's C parser, validated, else the strict one."""
    lines = text.splitlines()
    try:
        values = np.loadtxt(lines, dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        values = None
    # loadtxt skips blank lines and has its own messages: anything unexpected goes to the strict
    # parser, which says which line of which file is wrong.
    if (
        values is None
        or values.shape[0] != len(lines)
        or values.shape[1] not in (12, 13)
        or not np.isfinite(values).all()
    ):
        values = _parse_strictly(path, lines)
    return values


def load_kitti_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Load a KITTI-format pose file.

    Args:
        path: text file with 12 numbers a line (3x4 pose, row-major) or 13 (frame index + pose).
            Trailing blank lines are ignored; every other line must be a pose.

    Returns:
        ``poses`` ``(N, 4, 4)`` float64 in file order, and ``frame_ids`` ``(N,)`` int64 for the
        13-number variant (``None`` for the 12-number one, where line k is frame k).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: empty file, a line with a wrong count of numbers, a token that is not a
            number, a non-integer / negative / repeated frame index (the message names the file
            and the line number).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pose file {path} does not exist")
    text = path.read_text().rstrip()
    if not text:
        raise ValueError(f"{path}: empty pose file (expected one pose of 12 or 13 numbers a line)")
    values = _parse_pose_table(path, text)
    frame_ids = None
    if values.shape[1] == 13:
        ids = values[:, 0]
        frame_ids = ids.astype(np.int64)
        bad = (ids != frame_ids) | (ids < 0)
        if bad.any():
            line_no = int(np.argmax(bad)) + 1
            raise _malformed(
                path, line_no, f"frame index {float(ids[line_no - 1]):g} is not a non-negative integer"
            )
        order = np.argsort(frame_ids, kind="stable")
        repeated = np.flatnonzero(np.diff(frame_ids[order]) == 0)
        if len(repeated):
            line_no = int(order[repeated[0] + 1]) + 1
            raise _malformed(path, line_no, f"frame index {frame_ids[line_no - 1]} appears more than once")
        values = values[:, 1:]
    return as_homogeneous(values.reshape(-1, 3, 4)), frame_ids


def save_kitti_poses(path: str | Path, poses: np.ndarray, frame_ids: np.ndarray | None = None) -> Path:
    """Write poses in KITTI format (12 numbers a line, or 13 with a leading frame index).

    Args:
        path: output file; parent folders are created.
        poses: ``(N, 4, 4)`` or ``(N, 3, 4)`` camera-to-world poses.
        frame_ids: optional ``(N,)`` integer frame indices, written as the first column.

    Returns:
        The path written.
    """
    P = as_homogeneous(poses)
    rows = P[:, :3, :].reshape(len(P), 12)
    fmt = ["%.9e"] * 12
    if frame_ids is not None:
        ids = np.asarray(frame_ids)
        if ids.shape != (len(P),):
            raise ValueError(f"frame_ids: expected shape ({len(P)},) to match the poses, got {ids.shape}")
        rows = np.concatenate([ids.astype(np.float64)[:, None], rows], axis=1)
        fmt = ["%d"] + fmt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, fmt=fmt, delimiter=" ")
    return path


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` ``(qx, qy, qz, qw)``, ``qw >= 0``, of rotation matrices ``(..., 3, 3)``.

    Shepperd's method: each quaternion comes from the largest of its four squared components, so it is
    exact to rounding for any angle (a matrix that is not quite orthonormal gives the nearest one).

        >>> rotation_to_quaternion(np.diag([1.0, -1.0, -1.0]))  # 180 degrees about x
        array([1., 0., 0., 0.])
    """
    R = np.asarray(R, dtype=np.float64)
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # 4·(w², x², y², z²) from the diagonal; the largest is the stable pivot
    squares = np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22], -1)
    pivot = np.argmax(squares, axis=-1)
    root = np.sqrt(np.maximum(np.take_along_axis(squares, pivot[..., None], -1)[..., 0], 1e-300))
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s01, s02, s12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    # rows: (x, y, z, w) times 2·root for pivot w, x, y, z
    candidates = np.stack([
        np.stack([d21, d02, d10, root * root], -1),
        np.stack([root * root, s01, s02, d21], -1),
        np.stack([s01, root * root, s12, d02], -1),
        np.stack([s02, s12, root * root, d10], -1),
    ], -2)
    q = np.take_along_axis(candidates, pivot[..., None, None], -2)[..., 0, :] / (2 * root[..., None])
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:] < 0, -q, q)


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` ``(qx, qy, qz, qw)`` (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def save_tum_poses(path: str | Path, poses: np.ndarray, timestamps: np.ndarray) -> Path:
    """Write camera-to-world poses in TUM format: ``timestamp tx ty tz qx qy qz qw`` a line.

    Args:
        path: output file; parent folders are created.
        poses: ``(N, 4, 4)`` or ``(N, 3, 4)`` camera-to-world poses.
        timestamps: ``(N,)`` seconds.

    Returns:
        The path written.
    """
    P = as_homogeneous(poses)
    stamps = np.asarray(timestamps, dtype=np.float64)
    if stamps.shape != (len(P),):
        raise ValueError(f"timestamps: expected shape ({len(P)},) to match the poses, got {stamps.shape}")
    rows = np.concatenate([stamps[:, None], P[:, :3, 3], rotation_to_quaternion(P[:, :3, :3])], axis=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, fmt=["%.6f"] + ["%.9f"] * 7, delimiter=" ")
    return path


def load_tum_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Load a TUM-format trajectory (``#`` comment lines and blank lines skipped).

    Returns:
        ``timestamps`` ``(N,)`` float64 seconds and ``poses`` ``(N, 4, 4)`` float64 camera-to-world.

    Raises:
        FileNotFoundError: no such file. ValueError: a line without 8 numbers, or no pose at all
            (the message names the file and the line).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pose file {path} does not exist")
    rows = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        tokens = text.replace(",", " ").split()
        if len(tokens) != 8:
            raise _malformed(path, line_no, f"has {len(tokens)} numbers, expected 8 (timestamp tx ty tz qx qy qz qw)")
        try:
            rows.append([float(t) for t in tokens])
        except ValueError as err:
            raise _malformed(path, line_no, f"holds a non-number ({err})") from None
    if not rows:
        raise ValueError(f"{path}: no pose (expected lines of timestamp tx ty tz qx qy qz qw)")
    values = np.asarray(rows)
    poses = np.tile(np.eye(4), (len(values), 1, 1))
    poses[:, :3, 3] = values[:, 1:4]
    poses[:, :3, :3] = quaternion_to_rotation(values[:, 4:])
    return values[:, 0], poses


def sequence_name(seq: int | str) -> str:
    """Canonical sequence name: ``9``, ``"9"`` and ``"09"`` all give ``"09"``.

    Raises:
        ValueError: ``seq`` is not a non-negative integer or a string of digits.
    """
    if isinstance(seq, bool) or not isinstance(seq, int | str):
        raise ValueError(f"sequence {seq!r}: expected an integer or a string of digits like '09'")
    text = str(seq).strip()
    if not text.isdigit():
        raise ValueError(f"sequence {seq!r}: expected an integer or a string of digits like '09'")
    return f"{int(text):02d}"


def find_sequence_files(folder: str | Path) -> dict[str, Path]:
    """Pose files named by sequence (``NN.txt``) in a folder, keyed by canonical sequence name.

    Raises:
        FileNotFoundError: the folder does not exist.
        ValueError: two files name the same sequence (e.g. ``9.txt`` and ``09.txt``).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"folder {folder} does not exist")
    files: dict[str, Path] = {}
    for file in sorted(folder.iterdir()):
        match = _SEQUENCE_FILE.match(file.name)
        if match is None or not file.is_file():
            continue
        seq = sequence_name(match.group(1))
        if seq in files:
            raise ValueError(f"{folder}: both {files[seq].name} and {file.name} hold sequence {seq}")
        files[seq] = file
    return files


def load_method_folders(root: str | Path) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray | None]]]:
    """Load the trajectories of several methods stored as ``root/<method>/NN.txt``.

    Args:
        root: folder whose sub-folders are named by method and hold ``NN.txt`` pose files.

    Returns:
        ``{method: {seq: (poses (N,4,4), frame_ids (N,) or None)}}`` with methods and sequences sorted.

    Raises:
        FileNotFoundError: ``root`` does not exist.
        ValueError: no sub-folder of ``root`` holds a ``NN.txt`` pose file, or a file is malformed.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"method folder root {root} does not exist")
    methods = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        files = find_sequence_files(folder)
        if files:
            methods[folder.name] = {seq: load_kitti_poses(file) for seq, file in files.items()}
    if not methods:
        raise ValueError(
            f"{root}: no sub-folder holds a pose file named like 09.txt (expected root/<method>/NN.txt)"
        )
    return methods
