"""The weight EMA: its arithmetic, and that validation, best.ckpt and the test see the average."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

from conftest import compose_train, tiny_train_overrides
from fusionvo.checkpoint import EMA_KEY, load_model_checkpoint
from fusionvo.ema import WeightEMA
from fusionvo.train import train


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 2), nn.BatchNorm1d(2))


def test_average_follows_the_warm_up_decay_and_swaps_back() -> None:
    net = _net()
    ema = WeightEMA([("net", net)], decay=0.5)
    assert ema.names == ["net.0.weight", "net.0.bias", "net.1.weight", "net.1.bias",
                         "net.1.running_mean", "net.1.running_var"]  # num_batches_tracked (int) is not averaged
    w0 = net[0].weight.detach().clone()
    expected = w0.clone()
    for step, value in enumerate((1.0, -2.0, 4.0), start=1):
        with torch.no_grad():
            net[0].weight.fill_(value)
        ema.update()
        decay = min(0.5, (1 + step) / (10 + step))  # 0.1818, 0.25, 0.3077: the warm-up decay is in force
        expected = decay * expected + (1 - decay) * value
        assert torch.allclose(ema.average[0], expected, atol=1e-6)
    live = net[0].weight.detach().clone()
    ema.swap()
    assert ema.swapped and torch.allclose(net[0].weight, expected, atol=1e-6)
    with pytest.raises(RuntimeError, match="swapped"):
        ema.update()
    ema.swap()
    assert not ema.swapped and torch.equal(net[0].weight, live)

    other = WeightEMA([("net", _net())], decay=0.5)
    other.load_state_dict(ema.state_dict())
    assert other.num_updates == 3 and all(torch.equal(a, b) for a, b in zip(other.average, ema.average))
    with pytest.raises(ValueError, match="missing"):
        WeightEMA([("other", _net())], decay=0.5).load_state_dict(ema.state_dict())
    with pytest.raises(ValueError, match="decay"):
        WeightEMA([("net", net)], decay=1.0)


def test_validation_best_ckpt_and_test_use_the_average(tiny_dataset: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "ema"
    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=3), "fusion=rgb", "model.ema_decay=0.9",
                 "callbacks.last_checkpoint.every_n_train_steps=10", "callbacks.image_panels=null"]
    record = train(compose_train(overrides, run_dir=run_dir))
    assert record.status == "ok" and record.best_val["step"] == 3

    best = torch.load(run_dir / "checkpoints" / "best.ckpt", map_location="cpu", weights_only=False)
    last = torch.load(run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert EMA_KEY not in best and last[EMA_KEY]["num_updates"] == 3
    average, live = last[EMA_KEY]["average"], last["state_dict"]
    key = "pose_net.encoder.layer4.1.conv2.weight"
    assert not torch.allclose(average[key], live[key])  # three Adam steps apart from their average
    for name, value in average.items():  # best.ckpt was written during validation: it holds the average
        assert torch.equal(best["state_dict"][name], value), name

    # The full checkpoint, loaded for evaluation, gives the average too (not the live weights).
    _, pose_net, _ = load_model_checkpoint(run_dir / "checkpoints" / "last.ckpt")
    assert torch.equal(pose_net.state_dict()["encoder.layer4.1.conv2.weight"], average[key])
