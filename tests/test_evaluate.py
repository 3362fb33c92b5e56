"""fusionvo.evaluate on the reference KITTI trajectories: metrics.json, plots, comparisons, errors, the CLI."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import DATA
from fusionvo.evaluate import evaluate_predictions, normalize_sequences, results_table
from fusionvo.trajectory import load_kitti_poses, save_kitti_poses

REPO = Path(__file__).resolve().parents[1]
KITTI = DATA / "kitti_odometry"
GT_DIR = KITTI / "poses"
REFERENCE = json.loads((KITTI / "reference_metrics.json").read_text())["methods"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def copy_method(method: str, seqs: list[str], dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for seq in seqs:
        shutil.copy(KITTI / "reference_trajectories" / method / f"{seq}.txt", dest / f"{seq}.txt")
    return dest


def assert_png(path: Path) -> None:
    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 10_000, path


def test_evaluate_writes_metrics_and_plots(tmp_path: Path) -> None:
    pred_dir = copy_method("LTMVO", ["09", "10"], tmp_path / "LTMVO")
    evaluation = evaluate_predictions(pred_dir, GT_DIR, seqs=[9, "10"], alignment="7dof")
    assert evaluation.metrics_path == pred_dir / "metrics.json"
    written = json.loads(evaluation.metrics_path.read_text())
    assert written["alignment"] == "7dof" and written["sequences"] == ["09", "10"]
    ours = written["methods"]["LTMVO"]
    for seq in ("09", "10"):
        assert ours[seq]["t_rel"] == pytest.approx(REFERENCE["LTMVO"][seq]["t_rel_percent"], abs=2e-3)
        assert ours[seq]["ate_rmse"] == pytest.approx(REFERENCE["LTMVO"][seq]["ate_rmse_m"], abs=2e-3)
        assert sorted(ours[seq]["per_length"], key=int) == [str(n) for n in range(100, 900, 100)]
    assert ours["average"]["rpe_rot"] == pytest.approx((ours["09"]["rpe_rot"] + ours["10"]["rpe_rot"]) / 2)
    names = sorted(p.name for p in evaluation.plot_paths)
    assert names == sorted(
        f"{kind}_{s}.png" for kind in ("trajectory", "segment_errors", "rpe") for s in ("09", "10")
    )
    for path in evaluation.plot_paths:
        assert path.parent == pred_dir / "plots"
        assert_png(path)


def test_folder_of_methods_and_list_of_dirs_give_one_comparison(tmp_path: Path) -> None:
    copy_method("LTMVO", ["09", "10"], tmp_path / "cmp" / "LTMVO")
    copy_method("SC-SfMLearner", ["09", "10", "04"], tmp_path / "cmp" / "SC-SfMLearner")
    folder = evaluate_predictions(tmp_path / "cmp", GT_DIR, seqs=["09", "10"], plots=False)
    assert folder.metrics_path == tmp_path / "cmp" / "metrics.json"
    methods = json.loads(folder.metrics_path.read_text())["methods"]
    assert sorted(methods) == ["LTMVO", "SC-SfMLearner"]
    assert methods["SC-SfMLearner"]["10"]["r_rel"] == pytest.approx(
        REFERENCE["SC-SfMLearner"]["10"]["r_rel_deg_per_100m"], abs=2e-3
    )
    # Not every method has 04: with seqs unset that is an error that says what to do.
    with pytest.raises(
        FileNotFoundError, match=r"method LTMVO .* no prediction for sequence\(s\) 04 \(pass seqs="
    ):
        evaluate_predictions(tmp_path / "cmp", GT_DIR, write=False)

    listed = evaluate_predictions(
        [tmp_path / "cmp" / "LTMVO", tmp_path / "cmp" / "SC-SfMLearner"],
        GT_DIR,
        seqs=[9, 10],
        plots=True,
        out_dir=tmp_path / "report",
    )
    assert listed.summary == folder.summary
    assert (tmp_path / "report" / "metrics.json").is_file()
    assert_png(tmp_path / "report" / "plots" / "trajectory_10.png")
    table = results_table(listed.results, "7dof")
    assert table.row_count == 6  # 2 sequences + average, per method


def test_indexed_prediction_with_skipped_frames(tmp_path: Path) -> None:
    poses, _ = load_kitti_poses(KITTI / "reference_trajectories" / "SC-SfMLearner" / "04.txt")
    held = np.setdiff1d(np.arange(5, 271), np.arange(100, 120))  # starts late, drops 20 frames
    save_kitti_poses(tmp_path / "slam" / "04.txt", poses[held], frame_ids=held)
    result = evaluate_predictions(tmp_path / "slam", GT_DIR, write=False).results["slam"]["04"]
    np.testing.assert_array_equal(result.frame_ids, held)
    assert len(result.rpe_frame_ids) == len(held) - 2  # pairs across the two gaps are not consecutive
    full = evaluate_predictions(copy_method("SC-SfMLearner", ["04"], tmp_path / "sc"), GT_DIR, write=False)
    assert 0 < result.num_segments < full.results["sc"]["04"].num_segments


def test_sequences_given_as_ints_or_strings() -> None:
    assert normalize_sequences([9, "10", "09", 0]) == ["00", "09", "10"]
    assert normalize_sequences("9") == ["09"]
    assert normalize_sequences(None) is None
    with pytest.raises(ValueError, match="empty list"):
        normalize_sequences([])


def test_errors_name_the_problem(tmp_path: Path) -> None:
    pred = copy_method("SC-SfMLearner", ["09"], tmp_path / "pred")
    shutil.copy(pred / "09.txt", pred / "11.txt")
    with pytest.raises(
        FileNotFoundError, match=r"no ground truth for sequence 11: .*poses/11\.txt does not exist"
    ):
        evaluate_predictions(pred, GT_DIR, seqs=[11], write=False)
    with pytest.raises(FileNotFoundError, match="method pred .* no prediction for sequence\\(s\\) 10"):
        evaluate_predictions(pred, GT_DIR, seqs=[10], write=False)

    short = tmp_path / "short"
    short.mkdir()
    (short / "09.txt").write_text("\n".join((pred / "09.txt").read_text().splitlines()[:1500]) + "\n")
    with pytest.raises(
        ValueError, match=r"short/09\.txt: prediction has 1500 poses but the ground truth has 1591"
    ):
        evaluate_predictions(short, GT_DIR, write=False)

    lines = (pred / "09.txt").read_text().splitlines()
    lines[41] = " ".join(lines[41].split()[:11])
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "09.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"broken/09\.txt:42: has 11 numbers, expected 12"):
        evaluate_predictions(tmp_path / "broken", GT_DIR, write=False)

    with pytest.raises(ValueError, match="alignment 'umeyama'"):
        evaluate_predictions(pred, GT_DIR, seqs=[9], alignment="umeyama", write=False)
    with pytest.raises(FileNotFoundError, match="pred_dir .*nowhere does not exist"):
        evaluate_predictions(tmp_path / "nowhere", GT_DIR)
    (tmp_path / "nothing").mkdir()
    with pytest.raises(ValueError, match="no pose file named like 09.txt"):
        evaluate_predictions(tmp_path / "nothing", GT_DIR)


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fusionvo.evaluate", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_cli(tmp_path: Path) -> None:
    pred = copy_method("SC-SfMLearner", ["09", "10"], tmp_path / "sc")
    run = _cli(f"pred_dir={pred}", f"gt_dir={GT_DIR}", "seqs=[9,10]", "alignment=7dof", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "average" in run.stdout and "7.641" in run.stdout  # SC-SfMLearner 09 t_rel
    metrics = json.loads((pred / "metrics.json").read_text())["methods"]["sc"]
    assert metrics["10"]["ate_rmse"] == pytest.approx(
        REFERENCE["SC-SfMLearner"]["10"]["ate_rmse_m"], abs=2e-3
    )
    for kind in ("trajectory", "segment_errors", "rpe"):
        assert_png(pred / "plots" / f"{kind}_09.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sc"]  # no outputs/, .hydra or logs

    bad = _cli(f"pred_dir={pred}", f"gt_dir={GT_DIR}", 'seqs=["09","21"]', cwd=tmp_path)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        "error: method sc (" + str(pred) + ") has no prediction for sequence(s) 21"
    ]
