"""Reading a study: one :class:`JobRun` per job folder of a Hydra multirun (``collect``).

A job folder holds what ``fusionvo.train`` writes: ``metrics.json`` (its run record, with the commit
and config hash), ``config.yaml`` (resolved), ``.hydra/overrides.yaml`` and ``trajectories/NN.txt``.
A missing or broken record is a job with ``status`` "missing"/"failed", never an error.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from fusionvo.report.cost import JobCost, run_cost

AVERAGE = "average"
# Override keys that select the variant: they never become part of a row label.
FUSION_OVERRIDE_KEYS: tuple[str, ...] = ("variant", "fusion")  # in the order they name the row
# a condition block: {"09": {"normal": {"rpe_trans", "rpe_rot", "pairs"}, ...}, "average": {...}}
ConditionBlock = dict[str, dict[str, dict[str, float]]]


@dataclass
class JobRun:
    """One job of a multirun, as read from its folder. ``test``/``baseline`` map a sequence id (``"09"``,
    ``"average"``) to ``{"ate_rmse", "t_rel", ...}`` (empty for failed or missing jobs);
    ``conditions``/``baseline_conditions`` hold the RPE per camera condition (``test_conditions``)."""

    job_dir: Path
    job: str
    status: str  # "ok" | "failed" | "missing"
    error: str | None
    fusion: str
    seed: int | None
    overrides: dict[str, str]
    test: dict[str, dict[str, float]] = field(default_factory=dict)
    baseline: dict[str, dict[str, float]] = field(default_factory=dict)
    config: DictConfig | None = None
    launch_dir: Path | None = None  # where training was started (hydra.runtime.cwd): base of relative paths
    run_values: dict[str, float] = field(default_factory=dict)  # per-run values: depth abs_rel, exchanged %
    depth_init: str | None = None  # the checkpoint the depth net started from
    commit: str | None = None  # the commit the job ran at (metrics.json provenance)
    dirty: bool | None = None  # whether that checkout had uncommitted changes
    code_digest: str | None = None  # the training code's digest (metrics.json provenance)
    machine: str | None = None  # "CPU [ISA], precision" it trained on
    cost: JobCost | None = None  # train_seconds + data_seconds on the machine's CPU cores
    conditions: ConditionBlock = field(default_factory=dict)
    baseline_conditions: ConditionBlock = field(default_factory=dict)

    def trajectory_path(self, seq: str) -> Path:
        """Predicted camera-to-world trajectory of test sequence ``seq`` (KITTI format)."""
        return self.job_dir / "trajectories" / f"{seq}.txt"


def _machine(hardware: object) -> str | None:
    """``"AMD EPYC [AVX2], 32-true"`` of a record's ``provenance.hardware`` (None when it has none)."""
    if not isinstance(hardware, dict) or not hardware.get("cpu"):
        return None
    isa = hardware.get("cpu_isa")
    isa_text = f" [{', '.join(isa)}]" if isinstance(isa, list) and isa else ""
    gpu = f" + {hardware['gpu']}" if hardware.get("gpu") else ""
    precision = f", {hardware['precision']}" if hardware.get("precision") else ""
    return f"{hardware['cpu']}{isa_text}{gpu}{precision}"


def _first_line(text: str | None) -> str:
    """First non-empty line of an error message (tracebacks are long; a table cell is not)."""
    return next((line.strip() for line in (text or "").splitlines() if line.strip()), "no error message recorded")


#: A pose start that is the job's own depth start (a study's seed-block start) reads as this: a replicate.
SAME_AS_DEPTH_START = "the depth start"


def _read_overrides(path: Path) -> dict[str, str]:
    """``.hydra/overrides.yaml`` (a list of ``key=value`` strings) as a dict; {} when absent. A
    ``model.pose_init`` equal to ``model.depth_init`` reads :data:`SAME_AS_DEPTH_START`."""
    if not path.is_file():
        return {}
    raw = OmegaConf.load(path)
    if not isinstance(raw, ListConfig):
        raise ValueError(f"{path}: expected a YAML list of 'key=value' overrides, got {type(raw).__name__}")
    overrides: dict[str, str] = {}
    for item in raw:
        key, sep, value = str(item).partition("=")
        if not sep:
            raise ValueError(f"{path}: override {item!r} is not of the form key=value")
        overrides[key.lstrip("+~")] = value
    if overrides.get("model.pose_init") and overrides["model.pose_init"] == overrides.get("model.depth_init"):
        overrides["model.pose_init"] = SAME_AS_DEPTH_START
    return overrides


def _select(config: DictConfig | None, key: str) -> Any:
    """``OmegaConf.select`` that treats unresolvable interpolations (``${hydra:...}``) as absent."""
    if config is None:
        return None
    try:
        return OmegaConf.select(config, key, throw_on_resolution_failure=False)
    except Exception:  # noqa: BLE001 - a broken interpolation just means "not available here"
        return None


def _fusion_of(metrics: dict[str, Any], config: DictConfig | None, overrides: dict[str, str]) -> str:
    """The job's study row: metrics.json's variant (conf/variant/) or fusion, then the config, then the overrides."""
    for key in FUSION_OVERRIDE_KEYS:
        if isinstance(metrics.get(key), str):
            return metrics[key]
    value = _select(config, "fusion.name")
    if isinstance(value, str):
        return value
    for key in FUSION_OVERRIDE_KEYS:
        if key in overrides:
            return overrides[key]
    return "unknown"


def _seed_of(metrics: dict[str, Any], config: DictConfig | None, overrides: dict[str, str]) -> int | None:
    values = (metrics.get("seed"), _select(config, "seed"), overrides.get("seed"))
    return next((int(v) for v in values if isinstance(v, int) or (isinstance(v, str) and v.lstrip("-").isdigit())), None)


def metric_block(raw: Any, path: Path, name: str) -> dict[str, dict[str, float]]:
    """Validate a ``{"09": {"t_rel": ..}, ..., "average": {..}}`` block of metrics.json."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: '{name}' must map sequence ids to metric dicts, got {type(raw).__name__}")
    block: dict[str, dict[str, float]] = {}
    for seq, values in raw.items():
        if not isinstance(values, dict):
            raise ValueError(f"{path}: '{name}.{seq}' must be a dict of metrics, got {values!r}")
        # null is how metrics.json stores NaN (e.g. t_rel of a sequence shorter than 100 m)
        block[str(seq)] = {
            k: float("nan") if v is None else float(v) for k, v in values.items() if v is None or isinstance(v, int | float)
        }
    return block


def condition_block(raw: Any) -> ConditionBlock:
    """``test_conditions`` as ``{seq: {condition: {metric: float}}}``; {} when absent or malformed."""
    if not isinstance(raw, dict):
        return {}
    return {str(seq): {str(c): {k: float(v) for k, v in m.items() if isinstance(v, int | float)}
                       for c, m in conds.items() if isinstance(m, dict)}
            for seq, conds in raw.items() if isinstance(conds, dict)}


def _is_job_dir(path: Path) -> bool:
    return path.is_dir() and ((path / ".hydra").is_dir() or (path / "metrics.json").is_file())


def _job_sort_key(path: Path) -> tuple[tuple[int, int | str], ...]:
    # Hydra numbers jobs 0, 1, ..., 10 (a study's: seed0-0, ..., seed0-10): numbers in numeric order.
    return tuple((0, int(part)) if part.isdigit() else (1, part) for part in re.split(r"(\d+)", path.name) if part)


def read_job(job_dir: Path) -> JobRun:
    """Read one job folder; a missing metrics.json gives a ``status="missing"`` job, never an error."""
    job_dir = Path(job_dir)
    # fusionvo.train also writes the resolved config next to metrics.json; Hydra's copy keeps ${...}.
    config_path = next((p for p in (job_dir / "config.yaml", job_dir / ".hydra" / "config.yaml") if p.is_file()), None)
    config = OmegaConf.load(config_path) if config_path is not None else None
    if config is not None and not isinstance(config, DictConfig):
        raise ValueError(f"{config_path}: expected a YAML mapping, got {type(config).__name__}")
    overrides = _read_overrides(job_dir / ".hydra" / "overrides.yaml")
    hydra_path = job_dir / ".hydra" / "hydra.yaml"
    launch_dir = _select(OmegaConf.load(hydra_path), "hydra.runtime.cwd") if hydra_path.is_file() else None
    metrics_path = job_dir / "metrics.json"
    metrics: dict[str, Any] = {}
    status, error = "ok", None
    if not metrics_path.is_file():
        status, error = "missing", "metrics.json not found (job killed or still running?)"
    else:
        try:
            metrics = json.loads(metrics_path.read_text())
        except json.JSONDecodeError as exc:
            status, error = "failed", f"metrics.json is not valid JSON ({exc})"
        if status == "ok" and not isinstance(metrics, dict):
            status, error, metrics = "failed", "metrics.json does not hold a JSON object", {}
    test: dict[str, dict[str, float]] = {}
    baseline: dict[str, dict[str, float]] = {}
    if status == "ok":
        recorded = str(metrics.get("status", "ok"))
        test = metric_block(metrics.get("test"), metrics_path, "test")
        baseline = metric_block(metrics.get("baseline_straight"), metrics_path, "baseline_straight")
        if recorded != "ok":
            status, error = "failed", _first_line(metrics.get("error"))
            if recorded != "failed":
                error = f"status {recorded!r}: {error}"
        elif not [seq for seq in test if seq != AVERAGE]:
            status, error = "failed", "metrics.json has status 'ok' but no per-sequence 'test' results"
    run_values: dict[str, float] = {}
    if status == "ok":
        for name, block, key, scale in (("abs_rel", "test_depth", "abs_rel", 1.0),
                                        ("exchanged", "exchange", "mean_exchangeable", 100.0)):
            value = metrics[block].get(key) if isinstance(metrics.get(block), dict) else None
            if isinstance(value, int | float):
                run_values[name] = scale * float(value)
    provenance = metrics.get("provenance") if isinstance(metrics.get("provenance"), dict) else {}
    hardware = provenance["hardware"] if isinstance(provenance.get("hardware"), dict) else {}
    return JobRun(
        commit=provenance.get("commit") if isinstance(provenance.get("commit"), str) else None,
        dirty=provenance.get("dirty") if isinstance(provenance.get("dirty"), bool) else None,
        code_digest=provenance.get("code_digest") if isinstance(provenance.get("code_digest"), str) else None,
        machine=_machine(provenance.get("hardware")),
        cost=run_cost(metrics, hardware.get("cpu_count"), metrics.get("train_steps")),
        conditions=condition_block(metrics.get("test_conditions")) if status == "ok" else {},
        baseline_conditions=condition_block(metrics.get("baseline_straight_conditions")),
        run_values=run_values,
        depth_init=metrics.get("depth_init") if isinstance(metrics.get("depth_init"), str) else None,
        job_dir=job_dir,
        job=job_dir.name,
        status=status,
        error=None if error is None else _first_line(error),
        fusion=_fusion_of(metrics, config, overrides),
        seed=_seed_of(metrics, config, overrides),
        overrides=overrides,
        test=test if status == "ok" else {},
        baseline=baseline,
        config=config,
        launch_dir=Path(launch_dir) if isinstance(launch_dir, str) else None,
    )


def collect_runs(directory: str | Path) -> list[JobRun]:
    """Read every job of a Hydra multirun folder (or a single run folder), in job order.

    Raises:
        FileNotFoundError: ``directory`` does not exist.
        ValueError: it holds no job folder (no ``.hydra/`` nor ``metrics.json`` anywhere).
    """
    root = Path(directory)
    if not root.is_dir():
        raise FileNotFoundError(f"multirun folder {root} does not exist (expected DIR/<job>/metrics.json)")
    job_dirs = sorted((p for p in root.iterdir() if _is_job_dir(p)), key=_job_sort_key)
    if not job_dirs and _is_job_dir(root):
        job_dirs = [root]  # a single (non-multirun) run folder
    if not job_dirs:
        raise ValueError(f"{root} holds no job folders: expected Hydra multirun jobs DIR/<n>/ with .hydra/ or "
                         "metrics.json")
    return [read_job(p) for p in job_dirs]
