"""``python -m fusionvo.report DIR``: collect, tabulate, plot and write the report of a multirun folder."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from fusionvo.report.figures import plot_condition_errors, plot_trajectories
from fusionvo.report.heldout import heldout_table
from fusionvo.report.records import collect_runs
from fusionvo.report.render import print_table, write_report
from fusionvo.report.table import build_table
from fusionvo.utils.cli import run_hydra_app, run_job


def make_report(
    directory: str | Path,
    gt_dir: str | Path | None = None,
    alignment: str = "7dof",
    decimals: int = 2,
    plots: bool = True,
    quiet: bool = False,
    figure_sequence: str | None = None,
    figure_variants: Sequence[str] = ("rgb", "mlf"),
) -> dict[str, Any]:
    """Collect, tabulate, plot and write the report of a multirun folder; returns the paths.

    ``figure_sequence`` / ``figure_variants``: the per-frame error figure with the hard sections
    shaded (default the last test sequence, rgb and mlf).
    """
    runs = collect_runs(directory)
    table = build_table(runs)
    plot_paths: list[Path] = []
    figure, caption = None, None
    if plots and table.sequences:
        plot_paths, warnings = plot_trajectories(table, Path(directory) / "plots", gt_dir, alignment)
        figure, caption, more = plot_condition_errors(table, Path(directory) / "plots", figure_sequence,
                                                      figure_variants, gt_dir, alignment)
        table.notes.extend([*warnings, *more])
    paths = write_report(table, directory, decimals, plot_paths, title=f"Fusion study: {Path(directory).name}",
                         figure=(figure, caption) if figure is not None else None, heldout=heldout_table(runs))
    plot_paths += [figure] if figure is not None else []
    if not quiet:
        print_table(table, title=str(directory), decimals=decimals)
        print(f"wrote {paths['markdown']} and {paths['csv']}" + (f" and {len(plot_paths)} plots" if plots else ""))
    return {"table": table, **paths, "plots": plot_paths}


def task(cfg: DictConfig) -> None:
    """The Hydra task function: :func:`make_report` of ``dir`` (:func:`fusionvo.utils.cli.run_job`)."""
    run_job(lambda: _run(cfg), debug=cfg.get("debug", False), prog="fusionvo.report")


def _run(cfg: DictConfig) -> None:
    if OmegaConf.is_missing(cfg, "dir"):
        raise ValueError("no multirun folder given: python -m fusionvo.report DIR (or dir=DIR)")
    figure = cfg.get("figure") or {}
    make_report(cfg.dir, gt_dir=cfg.gt_dir, alignment=cfg.alignment, decimals=cfg.decimals, plots=cfg.plots,
                figure_sequence=figure.get("sequence"), figure_variants=list(figure.get("variants", ["rgb", "mlf"])))


# Hydra flags whose next argument is their value, not a positional DIR.
_HYDRA_FLAGS_WITH_VALUE = frozenset(
    {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd"}
)


def _positional_to_override(argv: list[str]) -> list[str]:
    """Let ``python -m fusionvo.report DIR`` mean ``dir=DIR`` (Hydra only takes key=value)."""
    converted: list[str] = []
    for i, arg in enumerate(argv):
        follows_flag = i > 0 and argv[i - 1] in _HYDRA_FLAGS_WITH_VALUE
        if "=" not in arg and not arg.startswith("-") and not follows_flag:
            arg = f"dir={arg}"
        converted.append(arg)
    return converted


def main(argv: list[str] | None = None) -> None:
    """``python -m fusionvo.report ARGS`` in this process (``argv``: ARGS, None: ``sys.argv[1:]``); a
    failure ends in ``SystemExit`` with the code of :mod:`fusionvo.utils.cli`."""
    args = _positional_to_override(list(sys.argv[1:] if argv is None else argv))
    run_hydra_app(task, "report", args, prog="fusionvo.report")


if __name__ == "__main__":
    main()
