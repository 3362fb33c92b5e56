"""How a study's rows are named and ordered: the swept keys, the paper's order, short path labels."""

from __future__ import annotations

from collections.abc import Sequence

from fusionvo.report.records import FUSION_OVERRIDE_KEYS, JobRun

PAPER_ORDER: tuple[str, ...] = ("rgb", "depth", "early", "late", "middle", "mlf")

# Keys that belong to a seed's replicate, not to a treatment: a study whose seeds were trained from
# different depth starts (one per machine) pools them; the report names each start with its seeds.
REPLICATE_KEYS = frozenset({"model.depth_init"})


def swept_keys(runs: Sequence[JobRun]) -> list[str]:
    """Override keys whose value differs between jobs, except the fusion, seed and replicate keys."""
    keys = sorted({k for run in runs for k in run.overrides})
    swept = []
    for key in keys:
        if key in FUSION_OVERRIDE_KEYS or key in REPLICATE_KEYS or key.split(".")[-1] == "seed" \
                or key.startswith("hydra."):
            continue
        if len({run.overrides.get(key) for run in runs}) > 1:
            swept.append(key)
    return swept


def fusion_rank(fusion: str) -> tuple[int, str]:
    return (PAPER_ORDER.index(fusion), "") if fusion in PAPER_ORDER else (len(PAPER_ORDER), fusion)


def short_paths(runs: Sequence[JobRun], swept: Sequence[str]) -> dict[str, str]:
    """Swept path values (a checkpoint of ``model.pose_init``, ...) by file name, where that names one path."""
    short: dict[str, str] = {}
    for key in swept:
        paths = {run.overrides[key] for run in runs if "/" in (run.overrides.get(key) or "")}
        names = {path: path.rsplit("/", 1)[-1] for path in paths}
        if len(set(names.values())) == len(names):
            short.update(names)
    return short


def row_label(fusion: str, params: dict[str, str], short: dict[str, str] | None = None) -> str:
    short = short or {}
    extra = ", ".join(f"{k}={short.get(v, v)}" for k, v in params.items() if v is not None)
    return f"{fusion} ({extra})" if extra else fusion


def param_sort_value(value: str | None) -> tuple[int, float, str]:
    # Numeric sweep values in numeric order (1e-3 before 1e-2), others alphabetically.
    if value is None:
        return (0, 0.0, "")
    try:
        return (1, float(value), value)
    except ValueError:
        return (2, 0.0, value)
