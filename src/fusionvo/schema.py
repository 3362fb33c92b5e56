"""The rules a fusionvo config obeys, each written once.

Every rule is a small function that raises :class:`ConfigError`, one line naming the key, the value and
what is expected. :func:`fusionvo.config_checks.validate_config` applies :data:`RULES` to a composed config
before anything is built; the constructors (:class:`~fusionvo.system.FusionVOSystem`, the datamodule, the
pose nets) call the same functions, so a Python-API user gets the same line. This module imports nothing
of fusionvo's, so any layer may use it.

    >>> expect_number("model.optimizer.lr", -1, low=0, low_open=True)
    Traceback (most recent call last):
    ...
    fusionvo.schema.ConfigError: model.optimizer.lr=-1: expected a number > 0
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any


class ConfigError(ValueError):
    """A configuration value fusionvo cannot run with (reported as one line, exit code 2)."""


#: What the depth stream of a pose net sees: the depth net's disparity or the data's true depth (the oracle).
DEPTH_SOURCES: tuple[str, ...] = ("predicted", "ground_truth")
#: Lightning's precisions that fusionvo trains in.
PRECISIONS: tuple[str, ...] = ("32-true", "32", "bf16-mixed", "16-mixed", "bf16-true", "16-true", "64-true")
#: Depth-net disparity scales (Monodepth2's four).
DEPTH_SCALES = 4


def _show(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def expect_int(key: str, value: Any, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an integer in ``[minimum, maximum]`` (booleans are not integers)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{key}={_show(value)}: expected an integer" + _range(minimum, maximum))
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        raise ConfigError(f"{key}={value}: expected an integer" + _range(minimum, maximum))
    return value


def _range(minimum: int | None, maximum: int | None) -> str:
    if minimum is not None and maximum is not None:
        return f" in {minimum}..{maximum}"
    if minimum is not None:
        return f" >= {minimum}"
    return f" <= {maximum}" if maximum is not None else ""


def expect_number(key: str, value: Any, *, low: float | None = None, high: float | None = None,
                  low_open: bool = False, high_open: bool = False, optional: bool = False) -> float | None:
    """``value`` as a finite number within the bounds (``*_open``: the bound itself is excluded).

    ``optional``: ``None`` is allowed (and returned).
    """
    if value is None and optional:
        return None
    bounds = []
    if low is not None:
        bounds.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        bounds.append(f"{'<' if high_open else '<='} {high:g}")
    if low is not None and high is not None:
        expected = f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    else:
        expected = "a number" + (f" {bounds[0]}" if bounds else "")
    expected += " or null" if optional else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key}={_show(value)}: expected {expected}")
    if ((low is not None and (value < low or (low_open and value == low)))
            or (high is not None and (value > high or (high_open and value == high)))):
        raise ConfigError(f"{key}={value}: expected {expected}")
    return float(value)


def expect_choice(key: str, value: Any, choices: Sequence[Any]) -> Any:
    """``value`` if it is one of ``choices``."""
    if value not in choices:
        raise ConfigError(f"{key}={_show(value)}: expected one of {', '.join(map(str, choices))}")
    return value


def expect_image_side(key: str, value: Any) -> int:
    """A network input side: a multiple of 32 (five halvings in the ResNet trunk), at least 64 (the depth
    decoder reflect-pads its 1/32 features, which needs 2 pixels there)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 64 or value % 32:
        raise ConfigError(f"{key}={_show(value)}: expected a multiple of 32, at least 64 (the networks need it)")
    return value


def expect_depth_range(min_depth: Any, max_depth: Any, prefix: str = "model") -> tuple[float, float]:
    """``(min_depth, max_depth)`` with ``0 < min_depth < max_depth``."""
    low = expect_number(f"{prefix}.min_depth", min_depth, low=0, low_open=True)
    high = expect_number(f"{prefix}.max_depth", max_depth, low=0, low_open=True)
    assert low is not None and high is not None
    if low >= high:
        raise ConfigError(f"{prefix}.min_depth={min_depth} >= {prefix}.max_depth={max_depth}: expected min < max")
    return low, high


def expect_depth_source(value: Any, train_depth: bool | None = None) -> str:
    """``fusion.depth_source``; ``ground_truth`` needs the true depth in training batches (``train_depth``,
    when known)."""
    expect_choice("fusion.depth_source", value, DEPTH_SOURCES)
    if value == "ground_truth" and train_depth is False:
        raise ConfigError("fusion.depth_source=ground_truth feeds the pose net the true depth: set "
                          "data.train_depth=true too (the data needs depth/ maps)")
    return value


def expect_loss_scales(scales: Any, pyramid: Any = None) -> int:
    """``model.loss.num_scales`` (1..4) within the image pyramid's ``data.num_scales`` (1..6)."""
    expect_int("model.loss.num_scales", scales, 1, DEPTH_SCALES)
    if pyramid is not None:
        expect_int("data.num_scales", pyramid, 1, 6)
        if pyramid < scales:
            raise ConfigError(f"data.num_scales={pyramid}: the loss reads {scales} scales "
                              f"(model.loss.num_scales), so the image pyramid needs at least {scales}")
    return scales


def expect_lr_scales(pose_lr_scale: Any, exchange_lr_scale: Any) -> None:
    """The pose net's and the exchange γ's learning-rate factors: positive (the second may be null)."""
    expect_number("model.pose_lr_scale", pose_lr_scale, low=0, low_open=True)
    expect_number("model.exchange_lr_scale", exchange_lr_scale, low=0, low_open=True, optional=True)


def _steps(key: str) -> Callable[[Any], Any]:
    return lambda v: expect_int(key, v, minimum=-1)


def _interval(value: Any) -> Any:
    if value is None or (isinstance(value, float) and 0 < value <= 1):
        return value
    return expect_int("trainer.val_check_interval", value, minimum=1)


#: ``{dotted key: rule}`` of the composed training config, checked where the key is present.
RULES: dict[str, Callable[[Any], Any]] = {
    "seed": lambda v: expect_int("seed", v),
    "trainer.max_steps": _steps("trainer.max_steps"),
    "trainer.max_epochs": _steps("trainer.max_epochs"),
    "trainer.val_check_interval": _interval,
    "trainer.log_every_n_steps": lambda v: expect_int("trainer.log_every_n_steps", v, minimum=1),
    "trainer.precision": lambda v: expect_choice("trainer.precision", str(v), PRECISIONS),
    "data.height": lambda v: expect_image_side("data.height", v),
    "data.width": lambda v: expect_image_side("data.width", v),
    "data.batch_size": lambda v: expect_int("data.batch_size", v, minimum=1),
    "data.eval_batch_size": lambda v: v is None or expect_int("data.eval_batch_size", v, minimum=1),
    "data.num_workers": lambda v: expect_int("data.num_workers", v, minimum=0),
    "data.num_scales": lambda v: expect_int("data.num_scales", v, 1, 6),
    "data.frame_stride": lambda v: expect_int("data.frame_stride", v, minimum=1),
    "model.optimizer.lr": lambda v: expect_number("model.optimizer.lr", v, low=0, low_open=True),
    "model.scheduler.gamma": lambda v: expect_number("model.scheduler.gamma", v, low=0, high=1, low_open=True),
    "model.scheduler_interval": lambda v: expect_choice("model.scheduler_interval", v, ("epoch", "step")),
    "model.ema_decay": lambda v: expect_number("model.ema_decay", v, low=0, high=1, low_open=True,
                                               high_open=True, optional=True),
    "model.depth_frozen_steps": lambda v: expect_int("model.depth_frozen_steps", v, minimum=0),
    "model.pose_init_parts": lambda v: expect_choice("model.pose_init_parts", v, ("all", "trunks")),
    "model.freeze_depth": lambda v: expect_choice("model.freeze_depth", v, (True, False)),
    "model.disparity_cache_mib": lambda v: expect_number("model.disparity_cache_mib", v, low=0),
    "model.loss.lambda_gc": lambda v: expect_number("model.loss.lambda_gc", v, low=0),
    "model.loss.lambda_smooth": lambda v: expect_number("model.loss.lambda_smooth", v, low=0),
    "model.loss.alpha": lambda v: expect_number("model.loss.alpha", v, low=0),
    "model.loss.ssim_weight": lambda v: expect_number("model.loss.ssim_weight", v, low=0, high=1),
    "fusion.lambda_reg": lambda v: expect_number("fusion.lambda_reg", v, low=0),
    "fusion.pose_net.threshold": lambda v: expect_number("fusion.pose_net.threshold", v, low=0, high=1,
                                                         low_open=True, high_open=True),
    "fusion.pose_net.output_scale": lambda v: expect_number("fusion.pose_net.output_scale", v, low=0,
                                                            low_open=True),
}
