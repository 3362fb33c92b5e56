"""The published results read the same on any checkout: no machine's paths, no lab-notebook narrative, and an
index that names every finding file. Pure file reads."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "experiments" / "results"
INDEX = RESULTS / "README.md"

# a filesystem root at the start of a path: not inside a URL (https://host/home/...) or a relative path (a/tmp/b)
ABSOLUTE_PATH = re.compile(r"(?<![\w.:/~-])/(?:work|home|root|tmp|mnt|Users|opt|srv)/")
SESSION = re.compile(r"\bsession\b", re.IGNORECASE)
ALLOWED_SESSION = re.compile(r"hparams session", re.IGNORECASE)
PROSE_ROOTS = ("README.md", "docs", "conf", "src", "experiments")
SKIPPED_DIRS = {"__pycache__", ".pytest_cache"}
LINK = re.compile(r"\]\(([^)\s#]+)(#[^)\s]*)?\)")


def _text_files(root: Path) -> list[Path]:
    paths = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return [p for p in paths
            if not any(part in SKIPPED_DIRS or part.endswith(".egg-info") for part in p.relative_to(REPO).parts)]


def _read_text(path: Path) -> str | None:
    data = path.read_bytes()
    if b"\0" in data:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def _index_targets() -> dict[Path, list[str]]:
    """The files the results index links to (resolved), with the anchors it links to in each."""
    targets: dict[Path, list[str]] = {}
    for target, anchor in LINK.findall(INDEX.read_text()):
        if "://" in target:
            continue
        targets.setdefault((INDEX.parent / target).resolve(), []).append(anchor.lstrip("#"))
    return targets


def _anchors(md: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown file."""
    out = set()
    for line in md.read_text().splitlines():
        if line.startswith("#"):
            text = re.sub(r"[`*~]", "", line.lstrip("#").strip().lower())
            out.add(re.sub(r"[^\w\- ]", "", text).replace(" ", "-"))
    return out


def test_no_results_file_holds_an_absolute_filesystem_path() -> None:
    offenders = []
    for path in _text_files(RESULTS):
        text = _read_text(path)
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if ABSOLUTE_PATH.search(line):
                offenders.append(f"{path.relative_to(REPO)}:{number}: {line.strip()[:120]}")
    assert not offenders, "absolute paths (write them relative to the checkout root):\n" + "\n".join(offenders[:20])


def test_no_prose_or_code_speaks_of_sessions() -> None:
    """'session' narrates how the work was done; only TensorBoard's "HParams session" is a thing of the software."""
    offenders = []
    for root in PROSE_ROOTS:
        for path in _text_files(REPO / root):
            text = _read_text(path)
            if text is None:
                continue
            for number, line in enumerate(text.splitlines(), 1):
                if SESSION.search(ALLOWED_SESSION.sub("", line)):
                    offenders.append(f"{path.relative_to(REPO)}:{number}: {line.strip()[:120]}")
    assert not offenders, f"{len(offenders)} lines speak of sessions:\n" + "\n".join(offenders[:30])


def test_every_file_the_results_index_links_to_exists() -> None:
    missing = [str(p.relative_to(REPO)) for p in _index_targets() if not p.exists()]
    assert not missing, f"the index links to missing files: {missing}"


def test_every_results_markdown_file_is_linked_from_the_index() -> None:
    linked = set(_index_targets())
    unlinked = [str(p.relative_to(REPO)) for p in sorted(RESULTS.rglob("*.md")) if p != INDEX and p.resolve() not in linked]
    assert not unlinked, f"finding files the index does not link: {unlinked}"


def test_every_anchor_the_results_index_links_to_is_a_heading() -> None:
    broken = [f"{p.relative_to(REPO)}#{a}" for p, anchors in _index_targets().items() if p.suffix == ".md" and p.exists()
              for a in anchors if a and a not in _anchors(p)]
    assert not broken, f"the index links to headings that do not exist: {broken}"
