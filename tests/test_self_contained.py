"""The suite needs nothing outside the repository: a copy of the checkout with no ``shared`` folder beside it
collects every test, and no test file builds a path to one (the reference data lives in ``tests/data``)."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import COLLECTED_IDS, REPO

COPIED = ("tests", "src", "conf", "docs", "pyproject.toml", "README.md", "Makefile")  # what the suite reads
COLLECTED = re.compile(r"^(?:(\d+)/)?(\d+) tests? collected")
SHARED = 'shared'  # the reference folder beside the checkout that the tests once read
# A string literal that names it outside the repository (a relative ../ one or the absolute /work one).
OUTSIDE_LITERAL = re.compile(r"(?:^|/)\.\.[/]shared\b|/work[/]shared\b")


def _tracked_files() -> list[str]:
    """What a clone holds of COPIED: tracked files plus untracked ones git does not ignore."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs a git checkout")
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "--", *COPIED],
        cwd=REPO, capture_output=True, text=True, check=True,
    ).stdout
    return sorted({f for f in listed.split("\0") if f and (REPO / f).is_file()})


def _start_collecting(root: Path, env: dict[str, str]) -> subprocess.Popen:
    """``python -m pytest --collect-only -q`` in ``root`` (and where it imported fusionvo from)."""
    return subprocess.Popen(
        [sys.executable, "-c",
         "import sys, fusionvo, pytest; print('fusionvo from', fusionvo.__file__);"
         " sys.exit(pytest.main(['--collect-only', '-q', '-p', 'no:cacheprovider']))"],
        cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _finish(proc: subprocess.Popen) -> tuple[int, str, list[str]]:
    """The exit code, the output (its first line, then the tail) and the node ids listed."""
    try:
        stdout, stderr = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    ids = [line for line in stdout.splitlines() if "::" in line]
    counted = [m for m in map(COLLECTED.match, stdout.splitlines()) if m]
    assert proc.returncode != 0 or [int(m.group(2)) for m in counted] == [len(ids)], stdout[-2000:]
    return proc.returncode, f"{stdout.partition(chr(10))[0]}\n...{stdout[-3000:]}\n{stderr[-3000:]}", ids


def _whole_suite_collected(config: pytest.Config) -> bool:
    """Whether this run collected the whole of tests/ (then its ids are the checkout's)."""
    if config.getoption("ignore") or config.getoption("ignore_glob") or config.getoption("lf", False):
        return False
    here = Path(config.invocation_params.dir)
    return all("::" not in a and (here / a).resolve() in (REPO, REPO / "tests") for a in config.args)


def test_a_copy_without_shared_collects_every_test(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    copy = tmp_path / "clone" / "fusionvo"
    for name in _tracked_files():
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, copy / name)
    assert not any((parent / SHARED).exists() for parent in copy.parents), f"a {SHARED} folder is above the copy"

    env = {k: v for k, v in os.environ.items() if k not in ("PYTEST_ADDOPTS", "PYTHONPATH")}
    # Run on its own, the test also collects the checkout (alongside, in a second process).
    checkout = None if _whole_suite_collected(request.config) else _start_collecting(REPO, env)
    try:
        rc, log, ids = _finish(_start_collecting(copy, {**env, "PYTHONPATH": str(copy / "src")}))
        assert rc == 0, f"the copy does not collect:\n{log}"
        assert log.startswith(f"fusionvo from {copy / 'src'}"), f"the copy imported another fusionvo:\n{log}"
        if checkout is None:
            expected = request.config.stash[COLLECTED_IDS]
        else:
            rc, log, expected = _finish(checkout)
            assert rc == 0, f"the checkout does not collect:\n{log}"
    finally:
        if checkout is not None and checkout.poll() is None:
            checkout.kill()
            checkout.communicate()
    assert len(ids) == len(expected), (
        f"the copy collects {len(ids)} tests, the checkout {len(expected)}; only in the checkout: "
        f"{sorted(set(expected) - set(ids))[:10]}, only in the copy: {sorted(set(ids) - set(expected))[:10]}"
    )


def outside_paths(source: str, depth: int) -> list[str]:
    """Places in ``source`` (a file ``depth`` folders below the repository root) that build a path to a
    SHARED folder or climb above the repository: joining SHARED with ``/``, ``Path()`` or ``join()``,
    ``parents[k]`` or ``.parent`` chains past the root, ``REPO.parent``, a SHARED literal outside it."""
    found = []
    for node in ast.walk(ast.parse(source)):
        line = getattr(node, "lineno", 0)
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and OUTSIDE_LITERAL.search(node.value):
            found.append(f"{line}: {node.value[:60]!r}")
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and _is_shared(node.right):
            found.append(f"{line}: / 'shared'")
        elif isinstance(node, ast.Call) and any(_is_shared(a) for a in node.args):
            func = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if func in ("Path", "PurePath", "joinpath", "join"):
                found.append(f"{line}: {func}(..., 'shared')")
        elif (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute)
              and node.value.attr == "parents" and isinstance(node.slice, ast.Constant)
              and isinstance(node.slice.value, int)
              and (node.slice.value >= depth or _is_root(node.value.value))):
            found.append(f"{line}: parents[{node.slice.value}]")
        elif isinstance(node, ast.Attribute) and node.attr == "parent":
            chain, base = 1, node.value
            while isinstance(base, ast.Attribute) and base.attr == "parent":
                chain, base = chain + 1, base.value
            if _is_root(base) or (chain > depth and "__file__" in ast.unparse(base)):
                found.append(f"{line}: {ast.unparse(node)}")
    return found


def _is_shared(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.strip("/") == SHARED


def _is_root(node: ast.AST) -> bool:
    return isinstance(node, ast.Name) and node.id in ("REPO", "ROOT", "REPO_ROOT")


def test_outside_paths_finds_the_ways_out() -> None:
    ways_out = ["Path(__file__).resolve().parents[{up}] / {shared!r}", "REPO.parent / {shared!r} / 'kitti'",
                "Path(__file__).parent.parent.parent", "DATA / {shared!r}", "Path(REPO, {shared!r})",
                "open('../{shared}/paper/tables.json')", "REPO.parents[0]", "x = '/work/{shared}/paper'"]
    for way_out in (w.format(up=2, shared=SHARED) for w in ways_out):
        assert outside_paths(way_out, depth=2), way_out
    for inside in ('Path(__file__).resolve().parents[1] / "conf"', 'Path(__file__).parent / "data"',
                   'DATA / "kitti_odometry"', f"layout = {SHARED!r}", 'Path(__file__).parent.parent'):
        assert not outside_paths(inside, depth=2), inside


def test_no_test_file_reaches_outside_the_repository() -> None:
    tests = REPO / "tests"
    found = {}
    for path in sorted(tests.rglob("*.py")):
        rel = path.relative_to(REPO)
        hits = outside_paths(path.read_text(), depth=len(rel.parts))
        if hits:
            found[str(rel)] = hits
    assert not found, f"test files that build a path outside the repository (use conftest.DATA): {found}"
