"""Which code trains a study: this checkout as it is, or one fixed commit in a git worktree.

``study.commit`` null: the jobs run this checkout's ``src/`` and ``conf/``. Set: the commit is checked out
once as a worktree under ``<root>/logs/study/worktrees/<sha>`` (reused while it holds that commit), and the
jobs run with its ``src`` first on ``PYTHONPATH``, hence its package and its ``conf/``
(:data:`fusionvo.utils.cli.CONF_DIR` follows the package). The jobs still run in ``<root>``: data, the
shared start's cache and the sweeps stay in the checkout the study is started from.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

from fusionvo.utils.cli import CONF_DIR
from fusionvo.utils.provenance import code_digest

WORKTREES = Path("logs") / "study" / "worktrees"


def checkout_root() -> Path:
    """The checkout this package runs from (its ``conf/`` beside ``src/``), else the current directory."""
    root = CONF_DIR.parent
    return root if (root / "src" / "fusionvo").is_dir() else Path.cwd()


def _git(where: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=where, capture_output=True, text=True, timeout=120)


def resolve_commit(repo: Path, commit: str) -> str:
    """The full sha of ``commit`` (a sha, a tag, a branch) in the repository of ``repo``.

    Raises:
        ValueError: ``repo`` is no git checkout or does not hold the commit.
    """
    try:
        done = _git(repo, "rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}")
    except OSError as err:
        raise ValueError(f"study.commit={commit}: git cannot run here ({err})") from None
    if done.returncode != 0:
        raise ValueError(f"study.commit={commit}: no such commit in {repo} (fetch it first)")
    return done.stdout.strip()


def head_of(folder: Path) -> str | None:
    """The commit checked out in ``folder`` (None when it is no git checkout)."""
    try:
        done = _git(folder, "rev-parse", "HEAD")
    except OSError:
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def ensure_worktree(repo: Path, commit: str, under: Path | None = None) -> tuple[Path, str]:
    """A detached worktree of ``commit`` at ``<under>/<sha>`` (default ``<repo>/logs/study/worktrees``).

    An existing one that holds the commit is reused; one that does not (a cut-off ``git worktree add``)
    is removed and made again.

    Returns:
        ``(worktree folder, full sha)``.
    """
    sha = resolve_commit(repo, commit)
    path = (Path(under) if under is not None else repo / WORKTREES) / sha
    if path.is_dir() and (path / ".git").exists() and head_of(path) == sha:
        return path, sha
    if path.exists():
        _git(repo, "worktree", "remove", "--force", str(path))
        _git(repo, "worktree", "prune")
        if path.exists():
            raise ValueError(f"study.commit={commit}: {path} exists and is not a worktree of {sha[:12]}: "
                             f"remove it")
    path.parent.mkdir(parents=True, exist_ok=True)
    done = _git(repo, "worktree", "add", "--detach", str(path), sha)
    if done.returncode != 0 or head_of(path) != sha:
        raise ValueError(f"study.commit={commit}: git worktree add failed: {done.stderr.strip()}")
    return path, sha


@dataclass(frozen=True)
class Code:
    """The code and configs that train a study's jobs.

    ``root``: the checkout (or worktree) holding them; ``commit``: its commit; ``dirty``: whether tracked
    files differ from it (None unknown); ``worktree``: whether it is a worktree made for ``study.commit``.
    """

    root: Path
    commit: str | None
    dirty: bool | None
    worktree: bool = False

    @property
    def conf_dir(self) -> Path:
        """The configs the jobs compose: the worktree's ``conf/``, else this package's."""
        return self.root / "conf" if self.worktree else CONF_DIR

    def env(self) -> dict[str, str] | None:
        """The jobs' environment: the worktree's ``src`` first on ``PYTHONPATH``; None: this process's."""
        if not self.worktree:
            return None
        path = os.environ.get("PYTHONPATH")
        return {**os.environ, "PYTHONPATH": os.pathsep.join([str(self.root / "src"), *([path] if path else [])])}

    def digest(self) -> str:
        """:func:`fusionvo.utils.provenance.code_digest` of ``root``: the same digest, the same code."""
        return code_digest(self.root)


def study_code(commit: str | None, repo: Path | None = None, under: Path | None = None) -> Code:
    """The :class:`Code` that trains a study: ``commit``'s worktree (at ``<under>/<sha>``, default
    ``<repo>/logs/study/worktrees``), or with ``commit`` None the checkout ``repo`` itself (default
    :func:`checkout_root`, the one this package runs from)."""
    repo = Path(repo) if repo is not None else checkout_root()
    if commit is None:
        head = head_of(repo)
        dirty = None
        if head is not None:
            status = _git(repo, "status", "--porcelain", "--untracked-files=no")
            dirty = bool(status.stdout.strip()) if status.returncode == 0 else None
        return Code(root=repo, commit=head, dirty=dirty)
    path, sha = ensure_worktree(repo, str(commit), under)
    return Code(root=path, commit=sha, dirty=False, worktree=True)
