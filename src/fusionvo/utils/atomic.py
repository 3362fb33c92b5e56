"""The one way fusionvo writes a file that a later run reads: a temporary file beside it, then a rename.

``os.replace`` within one folder is atomic on POSIX, so a process killed at any moment leaves either the
previous file or the new one whole, never half of either. A failed write (a full disk, a bad path) is
raised as :class:`WriteError`, one line naming the path; the previous file stays as it was.

    >>> from fusionvo.utils.atomic import atomic_write_text
    >>> atomic_write_text("/tmp/fusionvo-doc.txt", "hello\\n")  # doctest: +ELLIPSIS
    PosixPath('/tmp/fusionvo-doc.txt')
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


class WriteError(OSError):
    """A file could not be written (reported as one line naming the path)."""

    def __str__(self) -> str:
        return str(self.strerror) if self.strerror else super().__str__()


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _mode_for(target: Path) -> int:
    """The file mode a plain ``open(target, "w")`` would give: the old file's, else 0666 less the umask."""
    try:
        return target.stat().st_mode & 0o777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


@contextmanager
def atomic_path(path: str | Path, keep_previous: str | Path | None = None) -> Iterator[Path]:
    """Yield a temporary path in ``path``'s folder; on a clean exit it is renamed onto ``path``.

    For writers that want a file name (``torch.save``, ``cv2.imwrite``). On an error the temporary file
    is removed and ``path`` is left untouched. ``keep_previous``: a path in the same folder that the
    existing ``path`` is renamed to just before the new file replaces it (a kill between the two renames
    leaves the previous file there and no ``path``).
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        os.close(fd)
        os.chmod(tmp_name, _mode_for(target))  # mkstemp's 0600 would make every record private
    except OSError as err:
        raise WriteError(err.errno, f"{target}: cannot write here ({err.strerror or err})") from None
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        if keep_previous is not None and target.is_file():
            os.replace(target, keep_previous)
        os.replace(tmp, target)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, WriteError):
            raise
        raise WriteError(err.errno, f"{target}: could not be written ({err.strerror or err}); "
                                    f"the previous file, if any, is unchanged") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(target.parent)


@contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """``open(path, mode)`` whose content appears at ``path`` only when the block ends without error."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode {mode!r}: expected 'w' or 'wb'")
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as handle:
        yield handle


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns ``path``."""
    with atomic_open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return Path(path)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)
    return Path(path)


def atomic_save(path: str | Path, save: Callable[[Path], None]) -> Path:
    """Run ``save(tmp_path)`` (e.g. ``lambda p: torch.save(obj, p)``) and rename the result onto ``path``."""
    with atomic_path(path) as tmp:
        save(tmp)
    return Path(path)


def replace_dir(tmp: str | Path, target: str | Path, same: Callable[[Path, Path], bool] | None = None) -> None:
    """Move the finished folder ``tmp`` onto ``target``, the folder counterpart of :func:`atomic_path`.

    A previous ``target`` is renamed aside first and removed after, so a reader sees the old folder or the
    new one; ``same(target, tmp)`` true (e.g. equal fingerprints: another process finished the same
    folder first) keeps ``target`` as it is.
    """
    import shutil
    import uuid

    tmp, target = Path(tmp), Path(target)
    if not target.exists():
        os.replace(tmp, target)
        return
    if same is not None and same(target, tmp):
        return
    trash = target.parent / f".{target.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    os.replace(target, trash)
    os.replace(tmp, target)
    shutil.rmtree(trash, ignore_errors=True)
