"""Relative pose error per camera condition ("robustness by condition"), in NumPy.

The synthetic set writes ``sequences/NN/conditions.json`` per sequence: hard ``sections``
``[{"kind", "start", "length"}]`` and a per-frame ``label`` in :data:`CONDITIONS`. KITTI has no such
file: every frame is then ``"normal"``.

Pair rule: the RPE of a consecutive pair (t, t+1) belongs to a hard condition when either frame
carries that label; when the two frames carry different hard labels, frame t+1's wins; a pair of
two normal frames is ``"normal"``. So a pair that enters or leaves a hard section counts as hard:
the motion estimate of such a pair already depends on a hard frame.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from fusionvo.metrics.odometry import OdometryResult

__all__ = [
    "CONDITIONS",
    "average_by_condition",
    "condition_breakdown",
    "load_frame_conditions",
    "load_sections",
    "pair_conditions",
    "rpe_by_condition",
    "spread_by_condition",
]

CONDITIONS: tuple[str, ...] = ("normal", "overexposed", "low_light", "repetitive")
NORMAL = CONDITIONS[0]

ConditionTable = dict[str, dict[str, float]]  # {condition: {"rpe_trans", "rpe_rot", "pairs"}}


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object with 'sections' and 'label'")
    return data


def load_frame_conditions(path: Path | str | None, n_frames: int) -> np.ndarray:
    """Per-frame condition labels of one sequence.

    Args:
        path: the sequence's ``conditions.json``; None or a file that does not exist means every
            frame is ``"normal"`` (KITTI).
        n_frames: number of frames N of the sequence.

    Returns:
        ``(N,)`` object array of labels in :data:`CONDITIONS`.

    Raises:
        ValueError: the file's ``label`` list is missing, not N long, or holds an unknown label.
    """
    if path is None or not Path(path).is_file():
        return np.full(n_frames, NORMAL, dtype=object)
    path = Path(path)
    labels = _read_json(path).get("label")
    if not isinstance(labels, list) or len(labels) != n_frames:
        got = f"{len(labels)} labels" if isinstance(labels, list) else f"{type(labels).__name__}"
        raise ValueError(f"{path}: key 'label' holds {got}, expected a list of {n_frames} (one per frame)")
    unknown = sorted({str(v) for v in labels} - set(CONDITIONS))
    if unknown:
        raise ValueError(f"{path}: key 'label' holds unknown labels {unknown}, expected one of {list(CONDITIONS)}")
    return np.asarray(labels, dtype=object)


def load_sections(path: Path | str | None) -> list[tuple[str, int, int]]:
    """The hard sections of one sequence as ``(kind, start frame, length in frames)``; ``[]`` without a file.

    Raises:
        ValueError: a section without ``kind``/``start``/``length`` or of an unknown kind.
    """
    if path is None or not Path(path).is_file():
        return []
    path = Path(path)
    sections = []
    for entry in _read_json(path).get("sections", []):
        try:
            kind, start, length = str(entry["kind"]), int(entry["start"]), int(entry["length"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(
                f"{path}: key 'sections' holds {entry!r}, expected {{'kind': str, 'start': int, 'length': int}}"
            ) from None
        if kind not in CONDITIONS[1:]:
            raise ValueError(f"{path}: key 'sections' holds kind {kind!r}, expected one of {list(CONDITIONS[1:])}")
        sections.append((kind, start, length))
    return sections


def pair_conditions(frame_ids: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Condition of each consecutive pair (t, t+1) by the pair rule of the module docstring.

    Args:
        frame_ids: ``(K,)`` frame t of each pair.
        labels: ``(N,)`` per-frame labels.

    Returns:
        ``(K,)`` object array of labels.
    """
    t = np.asarray(frame_ids, dtype=np.int64)
    labels = np.asarray(labels, dtype=object)
    if len(t) and (t.min() < 0 or t.max() + 1 >= len(labels)):
        raise ValueError(
            f"pair frames {int(t.min())}..{int(t.max())} (t, t+1) do not fit the {len(labels)} frame labels"
        )
    first, second = labels[t], labels[t + 1]
    out = np.where(second != NORMAL, second, first)
    return out.astype(object)


def rpe_by_condition(
    rpe_frame_ids: np.ndarray, rpe_trans: np.ndarray, rpe_rot: np.ndarray, labels: np.ndarray
) -> ConditionTable:
    """Mean RPE per condition of one sequence.

    Args:
        rpe_frame_ids: ``(K,)`` frame t of each consecutive pair (``OdometryResult.rpe_frame_ids``).
        rpe_trans: ``(K,)`` translation error of each pair, m.
        rpe_rot: ``(K,)`` rotation error of each pair, deg.
        labels: ``(N,)`` per-frame labels (:func:`load_frame_conditions`).

    Returns:
        ``{condition: {"rpe_trans": mean m, "rpe_rot": mean deg, "pairs": K_c}}`` for each condition
        of :data:`CONDITIONS` that has at least one pair (pair rule: module docstring), in that order.
    """
    trans, rot = np.asarray(rpe_trans, dtype=np.float64), np.asarray(rpe_rot, dtype=np.float64)
    if not len(rpe_frame_ids) == len(trans) == len(rot):
        raise ValueError(
            f"rpe_by_condition: expected rpe_frame_ids, rpe_trans, rpe_rot of one length K, got "
            f"{len(rpe_frame_ids)}, {len(trans)}, {len(rot)}"
        )
    of_pair = pair_conditions(rpe_frame_ids, labels)
    table: ConditionTable = {}
    for condition in CONDITIONS:
        mine = of_pair == condition
        if mine.any():
            table[condition] = {
                "rpe_trans": float(trans[mine].mean()),
                "rpe_rot": float(rot[mine].mean()),
                "pairs": int(mine.sum()),
            }
    return table


def average_by_condition(per_seq: Mapping[str, Mapping[str, Mapping[str, float]]]) -> ConditionTable:
    """Pair-weighted mean over sequences of each condition's RPE.

    Weighted by pairs, not one vote per sequence: a condition may occur in one sequence only, or
    over a few frames of one and many of another, and a plain mean would give those few frames the
    weight of a whole sequence. The result is the mean over all pairs of that condition.

    Args:
        per_seq: ``{seq: {condition: {"rpe_trans", "rpe_rot", "pairs"}}}`` (:func:`rpe_by_condition`).

    Returns:
        ``{condition: {"rpe_trans", "rpe_rot", "pairs"}}`` with ``pairs`` the total.
    """
    table: ConditionTable = {}
    for condition in CONDITIONS:
        rows = [t[condition] for t in per_seq.values() if condition in t and t[condition]["pairs"] > 0]
        if not rows:
            continue
        pairs = np.array([r["pairs"] for r in rows], dtype=np.float64)
        table[condition] = {
            key: float(np.dot(pairs, [r[key] for r in rows]) / pairs.sum()) for key in ("rpe_trans", "rpe_rot")
        }
        table[condition]["pairs"] = int(pairs.sum())
    return table


def spread_by_condition(values: np.ndarray, labels: np.ndarray) -> dict[str, tuple[float, float, int]]:
    """``{condition: (mean, CV, count)}`` of a per-frame or per-pair quantity (CV = std / mean), for each
    condition of :data:`CONDITIONS` that ``labels`` (same length as ``values``) holds."""
    out = {}
    for kind in CONDITIONS:
        chosen = values[labels == kind]
        if len(chosen):
            out[kind] = (float(chosen.mean()), float(chosen.std() / chosen.mean()), len(chosen))
    return out


def condition_breakdown(
    results: Mapping[str, OdometryResult], labels: Mapping[str, np.ndarray]
) -> dict[str, ConditionTable]:
    """Per-condition RPE of several sequences and their pair-weighted average.

    Args:
        results: ``{seq: OdometryResult}``.
        labels: ``{seq: (N,) per-frame labels}``; a sequence not in it is all ``"normal"``.

    Returns:
        ``{seq: {condition: {...}}, ..., "average": {condition: {...}}}``.
    """
    out: dict[str, ConditionTable] = {}
    for seq, result in results.items():
        n_frames = int(result.rpe_frame_ids.max()) + 2 if len(result.rpe_frame_ids) else 0
        seq_labels = labels[seq] if seq in labels else np.full(n_frames, NORMAL, dtype=object)
        out[seq] = rpe_by_condition(
            result.rpe_frame_ids, result.rpe_trans_per_frame, result.rpe_rot_per_frame, seq_labels
        )
    out["average"] = average_by_condition(out)
    return out
