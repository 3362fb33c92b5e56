"""experiments/rpe_decomposition.py: the per-frame translation error split into step length and the rest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import load_experiment_script
from fusionvo.trajectory import chain_relative_poses, relative_poses
from fusionvo.utils.run_files import straight_motion_trajectory
from test_metrics import drive, noisy


def test_a_run_wrong_only_in_step_length_has_all_its_rpe_in_the_step_length() -> None:
    script = load_experiment_script("rpe_decomposition")
    gt = drive(300)
    motions = relative_poses(gt)
    factors = np.random.default_rng(3).uniform(0.6, 1.4, len(motions))
    motions[:, :3, 3] *= factors[:, None]  # true directions and rotations, wrong step lengths
    parts = script.decompose(chain_relative_poses(motions), gt)
    np.testing.assert_allclose(parts["rpe_t"], parts["speed_err"], atol=1e-9)
    assert parts["rpe_t"].mean() > 0.1
    np.testing.assert_allclose(parts["rpe_t_true_speed"], 0.0, atol=1e-9)
    summary = script.summarise([parts])
    assert summary["speed_cv"] == pytest.approx(np.std(factors) / np.mean(factors), rel=1e-6)


def test_a_step_that_ignores_the_speed_or_wanders_slowly_shows_in_correlation_and_lag() -> None:
    script = load_experiment_script("rpe_decomposition")
    gt = drive(400)
    motions = relative_poses(gt)
    true_len = np.linalg.norm(motions[:, :3, 3], axis=1)
    motions[:, :3, 3] *= (1.0 + 0.5 * np.sin(np.arange(len(motions)) / 15.0))[:, None]  # the speed swings
    swinging = chain_relative_poses(motions)
    follows = script.summarise([script.decompose(swinging, swinging)])  # a prediction equal to the truth
    assert follows["speed_corr"] == pytest.approx(1.0, abs=1e-9)
    # a step of about constant length on that drive (±5 % white noise): no correlation to its speed, and an
    # error as slow as the speed's swing
    noise = 1.0 + 0.05 * np.random.default_rng(0).standard_normal(len(motions))
    constant = motions.copy()
    constant[:, :3, 3] *= (true_len.mean() * noise / np.linalg.norm(constant[:, :3, 3], axis=1))[:, None]
    ignores = script.summarise([script.decompose(chain_relative_poses(constant), swinging)])
    assert abs(ignores["speed_corr"]) < 0.2 and ignores["err_lag1"] > 0.9
    # true steps with alternating ±10 % jitter: the error flips sign every frame
    jitter = motions.copy()
    jitter[:, :3, 3] *= (1.0 + 0.1 * (-1.0) ** np.arange(len(motions)))[:, None]
    flips = script.summarise([script.decompose(chain_relative_poses(jitter), swinging)])
    assert flips["err_lag1"] < -0.8 and flips["speed_corr"] > 0.9
    straight = script.summarise([script.decompose(straight_motion_trajectory(swinging), swinging)])
    assert np.isnan(straight["speed_corr"])  # a constant step has no correlation to report


def test_direction_errors_stay_when_the_step_length_is_made_true() -> None:
    script = load_experiment_script("rpe_decomposition")
    gt = drive(300)
    parts = script.decompose(noisy(gt, sigma_t=0.05), gt)
    assert parts["rpe_t_true_speed"].mean() > 0.02
    straight = script.decompose(straight_motion_trajectory(gt), gt)
    assert straight["rpe_t"].mean() > straight["rpe_t_true_speed"].mean()


def test_the_cli_tabulates_run_dirs_and_names_a_missing_ground_truth(tmp_path: Path, capsys) -> None:
    from fusionvo.trajectory import save_kitti_poses

    script = load_experiment_script("rpe_decomposition")
    gt = drive(150)
    (tmp_path / "gt").mkdir()
    save_kitti_poses(tmp_path / "gt" / "09.txt", gt)
    for name, pred in (("s-0", noisy(gt, seed=1)), ("s-1", noisy(gt, seed=2))):
        run = tmp_path / "jobs" / name
        (run / "trajectories").mkdir(parents=True)
        (run / "metrics.json").write_text('{"variant": "rgb"}')
        save_kitti_poses(run / "trajectories" / "09.txt", pred)
    assert script.main([str(tmp_path / "jobs"), "--gt-dir", str(tmp_path / "gt"), "--out", str(tmp_path / "t.md")]) == 0
    table = (tmp_path / "t.md").read_text()
    assert table.count("\n") == 5 and "| — |" in table and "| s-1 rgb |" in table and "| straight motion |" in table
    assert script.main([str(tmp_path / "jobs"), "--gt-dir", str(tmp_path)]) == 2
    assert "no ground truth" in capsys.readouterr().err
    (tmp_path / "jobs" / "s-1" / "trajectories" / "09.txt").write_text("1 0 0\n")
    assert script.main([str(tmp_path / "jobs"), "--gt-dir", str(tmp_path / "gt")]) == 2
    assert "09.txt:1:" in capsys.readouterr().err


def test_steps_shortened_in_a_low_light_section_show_in_its_ratio(tmp_path: Path) -> None:
    import json

    from fusionvo.trajectory import save_kitti_poses

    script = load_experiment_script("rpe_decomposition")
    gt = drive(200)
    motions = relative_poses(gt)
    motions[100:140, :3, 3] *= 0.5  # pairs 100..139 (frames 100..140) at half their length
    (tmp_path / "gt").mkdir()
    save_kitti_poses(tmp_path / "gt" / "09.txt", gt)
    run = tmp_path / "jobs" / "s-0"
    (run / "trajectories").mkdir(parents=True)
    (run / "metrics.json").write_text('{"variant": "rgb"}')
    save_kitti_poses(run / "trajectories" / "09.txt", chain_relative_poses(motions))
    labels = ["normal"] * 200
    labels[101:140] = ["low_light"] * 39  # with the pair rule, pairs 100..139 are low light
    (tmp_path / "seqs" / "09").mkdir(parents=True)
    (tmp_path / "seqs" / "09" / "conditions.json").write_text(json.dumps({"sections": [], "label": labels}))
    out = tmp_path / "t.md"
    assert script.main([str(tmp_path / "jobs"), "--gt-dir", str(tmp_path / "gt"),
                        "--conditions-dir", str(tmp_path / "seqs"), "--out", str(out)]) == 0
    row = next(line for line in out.read_text().splitlines() if line.startswith("| s-0 rgb |") and "/" in line)
    normal, low = (cell.strip() for cell in row.strip("|").split("|")[1:])
    # one 7-DoF scale for the sequence: the normal steps come out a little long, the dark ones at half that
    n_mean, n_cv = map(float, normal.split(" / "))
    l_mean, l_cv = map(float, low.split(" / "))
    assert l_mean == pytest.approx(0.5 * n_mean, abs=0.01) and n_cv < 0.01 and l_cv < 0.01
    assert 1.0 < n_mean < 1.2


def test_the_depth_scale_per_image_is_the_predicted_over_the_true_median() -> None:
    """experiments/depth_scale_by_condition.py: a depth net that predicts each image's truth times a known
    factor reports that factor, in frame order, whatever order the batches come in."""
    import torch

    from fusionvo.geometry import depth_to_disp
    from fusionvo.models import DepthOutput

    script = load_experiment_script("depth_scale_by_condition")
    factors = {0: [0.5, 1.0, 2.0], 1: [0.25, 0.75, 1.5]}
    truth = torch.linspace(2.0, 60.0, 8 * 24).reshape(1, 1, 8, 24)

    class ScaledTruth(torch.nn.Module):  # reads its factor off the image's first pixel
        def forward(self, image: torch.Tensor) -> DepthOutput:
            return DepthOutput(disp=[depth_to_disp(truth * image[:, :1, :1, :1], 0.01, 100.0)])

    order = [(1, 2), (0, 0), (0, 2), (1, 0), (0, 1), (1, 1)]  # (sequence, frame), shuffled
    batches = []
    for pair in zip(order[::2], order[1::2]):
        frames = torch.stack([torch.full((3, 3, 8, 24), factors[s][i]) for s, i in pair])
        batches.append({"frames": frames, "depth_gt": truth.expand(2, -1, -1, -1),
                        "seq_id": torch.tensor([s for s, _ in pair]), "index": torch.tensor([i for _, i in pair])})
    scales = script.image_scales(ScaledTruth(), batches, 0.01, 100.0)
    assert sorted(scales) == [0, 1]
    for seq, expected in factors.items():
        np.testing.assert_allclose(scales[seq], expected, rtol=1e-4)
    with pytest.raises(ValueError, match="no depth_gt"):
        script.image_scales(ScaledTruth(), [{k: v for k, v in batches[0].items() if k != "depth_gt"}], 0.01, 100.0)
