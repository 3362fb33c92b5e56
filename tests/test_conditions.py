"""RPE per camera condition: labels and sections from conditions.json, the pair rule, the
pair-weighted average, the shaded rpe plot, the evaluator's block and a tiny run's metrics.json."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import compose_train, tiny_train_overrides
from fusionvo.metrics import (
    average_by_condition,
    condition_breakdown,
    kitti_odometry_metrics,
    load_frame_conditions,
    load_sections,
    rpe_by_condition,
)
from fusionvo.trajectory import chain_relative_poses

#         frame:  0         1         2              3              4         5            6             7
LABELS = ["normal", "normal", "overexposed", "overexposed", "normal", "low_light", "repetitive", "normal"]
SECTIONS = [("overexposed", 2, 2), ("low_light", 5, 1), ("repetitive", 6, 1)]


def write_conditions(path: Path, labels: list[str], sections: list[tuple[str, int, int]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {
        "sections": [{"kind": k, "start": s, "length": n} for k, s, n in sections],
        "gain": [1.0] * len(labels),
        "darkness": [0.0] * len(labels),
        "label": labels,
    }
    path.write_text(json.dumps(data))
    return path


def weighted_rpe(table: dict, key: str) -> float:
    pairs = sum(row["pairs"] for row in table.values())
    return sum(row[key] * row["pairs"] for row in table.values()) / pairs


# ---------------------------------------------------------------------------------- loading


def test_labels_and_sections_are_read_from_conditions_json(tmp_path: Path) -> None:
    path = write_conditions(tmp_path / "conditions.json", LABELS, SECTIONS)
    labels = load_frame_conditions(path, 8)
    assert labels.shape == (8,) and labels.tolist() == LABELS
    assert load_sections(path) == SECTIONS


def test_a_missing_file_means_every_frame_is_normal(tmp_path: Path) -> None:
    for path in (None, tmp_path / "absent.json"):
        assert load_frame_conditions(path, 5).tolist() == ["normal"] * 5
        assert load_sections(path) == []


def test_a_wrong_length_or_unknown_label_is_one_clear_error_naming_the_file(tmp_path: Path) -> None:
    short = write_conditions(tmp_path / "short" / "conditions.json", LABELS[:6], [])
    with pytest.raises(ValueError, match=r"short/conditions.json: key 'label' holds 6 labels, expected a list of 8"):
        load_frame_conditions(short, 8)
    foggy = write_conditions(tmp_path / "foggy" / "conditions.json", [*LABELS[:7], "fog"], [])
    with pytest.raises(ValueError, match=r"foggy/conditions.json: key 'label' holds unknown labels \['fog'\]") as err:
        load_frame_conditions(foggy, 8)
    assert "\n" not in str(err.value)


def test_the_tiny_dataset_without_hard_cases_is_all_normal(tiny_dataset: Path) -> None:
    from conftest import TINY_SIZE
    from fusionvo.data import KittiOdometryDataModule

    dm = KittiOdometryDataModule(tiny_dataset, *TINY_SIZE, num_workers=0)
    labels = dm.frame_conditions("test")
    assert list(labels) == ["04"] and labels["04"].tolist() == ["normal"] * 8
    assert dm.condition_sections("test") == {"04": []}


# ---------------------------------------------------------------------------- per condition


def test_rpe_by_condition_gives_the_hand_computed_means_and_pair_counts() -> None:
    # pairs t=0..6: (n,n) normal; (n,o) (o,o) (o,n) overexposed; (n,l) low_light; (l,r) (r,n) repetitive
    frames = np.arange(7)
    trans = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    rot = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    table = rpe_by_condition(frames, trans, rot, np.array(LABELS, dtype=object))
    assert list(table) == ["normal", "overexposed", "low_light", "repetitive"]
    assert table["normal"] == pytest.approx({"rpe_trans": 0.1, "rpe_rot": 1.0, "pairs": 1})
    assert table["overexposed"] == pytest.approx({"rpe_trans": 0.3, "rpe_rot": 3.0, "pairs": 3})
    assert table["low_light"] == pytest.approx({"rpe_trans": 0.5, "rpe_rot": 5.0, "pairs": 1})
    assert table["repetitive"] == pytest.approx({"rpe_trans": 0.65, "rpe_rot": 6.5, "pairs": 2})
    assert isinstance(table["repetitive"]["pairs"], int)


def test_a_pair_at_a_section_boundary_counts_as_the_hard_condition() -> None:
    labels = np.array(["normal", "normal", "normal", "low_light", "low_light", "normal"], dtype=object)
    trans = np.array([1.0, 2.0, 10.0, 20.0, 30.0])  # pairs (0,1) (1,2) | (2,3) enters, (3,4), (4,5) leaves
    table = rpe_by_condition(np.arange(5), trans, trans / 10, labels)
    assert table["normal"]["pairs"] == 2 and table["normal"]["rpe_trans"] == pytest.approx(1.5)
    assert table["low_light"]["pairs"] == 3 and table["low_light"]["rpe_trans"] == pytest.approx(20.0)
    assert "overexposed" not in table  # a condition without a pair is left out
    # two different hard labels: frame t+1's wins
    mixed = np.array(["overexposed", "repetitive"], dtype=object)
    assert list(rpe_by_condition(np.array([0]), np.array([1.0]), np.array([1.0]), mixed)) == ["repetitive"]


def test_only_the_pairs_the_prediction_holds_are_counted() -> None:
    # an indexed prediction holding pairs t=1 and t=4 only: (n,o) overexposed and (n,l) low_light
    table = rpe_by_condition(np.array([1, 4]), np.array([2.0, 4.0]), np.array([0.2, 0.4]),
                             np.array(LABELS, dtype=object))
    assert {k: v["pairs"] for k, v in table.items()} == {"overexposed": 1, "low_light": 1}
    with pytest.raises(ValueError, match="do not fit the 8 frame labels"):
        rpe_by_condition(np.array([7]), np.array([1.0]), np.array([1.0]), np.array(LABELS, dtype=object))


def test_the_average_over_sequences_is_weighted_by_pairs() -> None:
    per_seq = {
        "09": {"normal": {"rpe_trans": 1.0, "rpe_rot": 2.0, "pairs": 3},
               "overexposed": {"rpe_trans": 4.0, "rpe_rot": 8.0, "pairs": 1}},
        "10": {"normal": {"rpe_trans": 2.0, "rpe_rot": 1.0, "pairs": 1}},
    }
    average = average_by_condition(per_seq)
    assert average["normal"] == pytest.approx({"rpe_trans": 1.25, "rpe_rot": 1.75, "pairs": 4})  # not (1 + 2) / 2
    assert average["overexposed"] == pytest.approx({"rpe_trans": 4.0, "rpe_rot": 8.0, "pairs": 1})  # 09 only


def test_condition_breakdown_of_results_partitions_the_overall_rpe() -> None:
    steps = np.broadcast_to(np.eye(4), (7, 4, 4)).copy()
    steps[:, 2, 3] = 1.0
    gt = chain_relative_poses(steps)
    noisy = steps.copy()
    noisy[:, 0, 3] = [0.0, 0.3, -0.1, 0.2, 0.0, 0.4, -0.2]
    result = kitti_odometry_metrics(chain_relative_poses(noisy), gt, "none")
    out = condition_breakdown({"04": result, "05": result}, {"04": np.array(LABELS, dtype=object)})
    assert set(out) == {"04", "05", "average"}
    assert out["05"] == {"normal": pytest.approx({"rpe_trans": result.rpe_trans, "rpe_rot": result.rpe_rot,
                                                  "pairs": 7})}  # no labels: all normal
    assert weighted_rpe(out["04"], "rpe_trans") == pytest.approx(result.rpe_trans)
    assert out["average"]["normal"]["pairs"] == 8 and out["average"]["repetitive"]["pairs"] == 2


# ------------------------------------------------------------------------------------ plot


def test_the_rpe_plot_shades_one_span_per_section_and_one_legend_entry_per_kind(tmp_path: Path) -> None:
    from fusionvo.plots import plot_rpe_along_sequence

    frames, trans = np.arange(99), np.linspace(0.0, 1.0, 99)
    sections = [("overexposed", 10, 15), ("low_light", 40, 10), ("low_light", 60, 5), ("repetitive", 80, 12)]
    png = plot_rpe_along_sequence({"mlf": (frames, trans)}, tmp_path / "rpe.png", "Sequence 09", sections=sections)
    assert png == tmp_path / "rpe.png" and png.read_bytes()[:4] == b"\x89PNG"
    svg = plot_rpe_along_sequence({"mlf": (frames, trans)}, tmp_path / "rpe.svg", "Sequence 09",
                                  sections=sections).read_text()
    assert sorted(re.findall(r'id="(section-\d+-\w+)"', svg)) == [
        "section-0-overexposed", "section-1-low_light", "section-2-low_light", "section-3-repetitive"]
    assert svg.count("<!-- low light -->") == 1  # legend: one entry per kind, not per span
    plain = plot_rpe_along_sequence({"mlf": (frames, trans)}, tmp_path / "plain.svg").read_text()
    assert 'id="section-' not in plain


# ------------------------------------------------------------------------------- evaluator


def test_the_evaluator_reports_conditions_when_the_dataset_has_them(tmp_path: Path) -> None:
    from fusionvo.evaluate import evaluate_predictions
    from fusionvo.trajectory import save_kitti_poses

    steps = np.broadcast_to(np.eye(4), (7, 4, 4)).copy()
    steps[:, 2, 3] = 1.0
    save_kitti_poses(tmp_path / "data" / "poses" / "04.txt", chain_relative_poses(steps))
    write_conditions(tmp_path / "data" / "sequences" / "04" / "conditions.json", LABELS, SECTIONS)
    steps[:, 0, 3] = [0.0, 0.3, -0.1, 0.2, 0.0, 0.4, -0.2]
    save_kitti_poses(tmp_path / "pred" / "04.txt", chain_relative_poses(steps))

    evaluation = evaluate_predictions(tmp_path / "pred", tmp_path / "data" / "poses", alignment="none")
    written = json.loads(evaluation.metrics_path.read_text())
    block = written["conditions"]["pred"]
    assert set(block) == {"04", "average"}
    assert {k: v["pairs"] for k, v in block["04"].items()} == {
        "normal": 1, "overexposed": 3, "low_light": 1, "repetitive": 2}
    assert weighted_rpe(block["04"], "rpe_trans") == pytest.approx(written["methods"]["pred"]["04"]["rpe_trans"])
    assert evaluation.sections == {"04": SECTIONS}

    shutil.rmtree(tmp_path / "data" / "sequences")  # KITTI: no conditions, no block
    kitti = evaluate_predictions(tmp_path / "pred", tmp_path / "data" / "poses", alignment="none", plots=False)
    assert "conditions" not in json.loads(kitti.metrics_path.read_text())


# ------------------------------------------------------------------------------ tiny run


def test_a_tiny_run_writes_test_and_baseline_conditions_into_metrics_json(tiny_dataset: Path, tmp_path: Path) -> None:
    from fusionvo.train import train

    root = tmp_path / "data"
    shutil.copytree(tiny_dataset, root)
    # the tiny set has no hard cases: give test sequence 04 an over-exposed stretch, frames 3-4
    labels = ["normal"] * 3 + ["overexposed"] * 2 + ["normal"] * 3
    write_conditions(root / "sequences" / "04" / "conditions.json", labels, [("overexposed", 3, 2)])
    run_dir = tmp_path / "run"
    overrides = [*tiny_train_overrides(root, max_steps=1), "fusion=rgb", "callbacks.last_checkpoint=null"]
    train(compose_train(overrides, run_dir=run_dir))

    metrics = json.loads((run_dir / "metrics.json").read_text())
    for conditions, overall in (("test_conditions", "test"), ("baseline_straight_conditions", "baseline_straight")):
        block = metrics[conditions]
        assert set(block) == {"04", "average"}
        for condition, row in block["04"].items():
            assert block["average"][condition] == pytest.approx(row)  # one sequence: its own average
        # pairs t=2 (n,o), 3 (o,o), 4 (o,n) are over-exposed; t=0, 1, 5, 6 normal
        assert {k: v["pairs"] for k, v in block["04"].items()} == {"normal": 4, "overexposed": 3}
        for key in ("rpe_trans", "rpe_rot"):
            assert weighted_rpe(block["04"], key) == pytest.approx(metrics[overall]["04"][key], rel=1e-9)
    assert (run_dir / "plots" / "rpe_04.png").stat().st_size > 0
