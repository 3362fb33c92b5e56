"""The model summary at fit start: each submodule's parameters, without the FLOPs column.

Lightning counts FLOPs only for a module with an ``example_input_array``; fusionvo's take several inputs,
so its count reads 0. This summary prints what is measured: name, type, parameters, train/eval mode.
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch.callbacks import ModelSummary
from lightning.pytorch.utilities.model_summary import get_formatted_model_size, get_human_readable_count


class ParameterSummary(ModelSummary):
    """A rich table of the submodules (``max_depth`` levels) and the parameter totals."""

    @staticmethod
    def summarize(summary_data: list[tuple[str, list[str]]], total_parameters: int, trainable_parameters: int,
                  model_size: float, total_training_modes: dict[str, int], total_flops: int = 0,
                  **summarize_kwargs: Any) -> None:
        from rich import get_console
        from rich.table import Table

        columns = [(name, values) for name, values in summary_data if name in ("Name", "Type", "Params", "Mode")]
        table = Table(header_style="bold magenta")
        table.add_column(" ", style="dim")
        for name, _ in columns:
            table.add_column(name, justify="right" if name == "Params" else "left", no_wrap=True)
        rows = list(zip(*(values for _, values in columns)))
        for index, row in enumerate(rows):
            table.add_row(str(index), *row)
        console = get_console()
        console.print(table)
        console.print(f"[bold]Parameters[/]: {get_human_readable_count(int(trainable_parameters))} trainable, "
                      f"{get_human_readable_count(int(total_parameters - trainable_parameters))} frozen, "
                      f"{get_formatted_model_size(model_size)} MB")
