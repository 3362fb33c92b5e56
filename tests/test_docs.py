"""docs/architecture.md cannot drift: the constructor signatures it lists are the code's."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def documented_parameters(name: str) -> list[str]:
    """Parameter names of the ``name(...)`` signature in the doc (comments dropped, nesting respected)."""
    text = DOC.read_text()
    match = re.search(rf"^\s*{re.escape(name)}\(", text, flags=re.MULTILINE)
    assert match, f"docs/architecture.md lists no {name}(...) signature"
    depth, start, body = 1, match.end(), []
    for line in text[start:].splitlines(keepends=True):
        line = line.split("#", 1)[0]
        for i, char in enumerate(line):
            depth += {"(": 1, "[": 1, "{": 1, ")": -1, "]": -1, "}": -1}.get(char, 0)
            if depth == 0:
                body.append(line[:i])
                break
        else:
            body.append(line)
            continue
        break
    params, level, token = [], 0, ""
    for char in "".join(body) + ",":
        if char in "([{":
            level += 1
        elif char in ")]}":
            level -= 1
        if char == "," and level == 0:
            name_part = re.split(r"[=:]", token, maxsplit=1)[0].strip()
            if name_part:
                params.append(name_part)
            token = ""
        else:
            token += char
    return params


def _targets():
    from fusionvo.data import KittiOdometryDataModule
    from fusionvo.losses import SelfSupervisedLoss
    from fusionvo.models import DepthNet
    from fusionvo.system import FusionVOSystem

    return {"FusionVOSystem": FusionVOSystem, "KittiOdometryDataModule": KittiOdometryDataModule,
            "SelfSupervisedLoss": SelfSupervisedLoss, "DepthNet": DepthNet}


@pytest.mark.parametrize("name", ["FusionVOSystem", "KittiOdometryDataModule", "SelfSupervisedLoss", "DepthNet"])
def test_the_documented_signature_is_the_codes(name: str) -> None:
    code = [p for p in inspect.signature(_targets()[name].__init__).parameters if p != "self"]
    assert documented_parameters(name) == code
