"""Atomic file writes: a temporary file in the same folder, then a rename.

An interrupted run never leaves a file that looks complete. :func:`check_folder` and
:func:`writing` turn an output folder the user named that cannot be written (not a folder, no
permission, a read-only or full file system) into one :class:`~ddrobot.errors.InputError`.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from ddrobot.errors import InputError

__all__ = ["atomic_write", "atomic_write_text", "check_folder", "writing"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then rename it into place."""
    dst = Path(path)
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dst


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_text(text))


def _missing(folder: Path) -> list[Path]:
    """The folders of ``folder``'s path (itself first) that do not exist yet, up to an existing one."""
    out = []
    p = folder.absolute()
    while not p.exists() and p != p.parent:
        out.append(p)
        p = p.parent
    if not p.is_dir():
        raise InputError(f"{p} exists and is not a folder")
    return out


def _remove_empty(folders: list[Path]) -> None:
    for p in folders:  # deepest first
        try:
            p.rmdir()
        except OSError:
            return


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


def check_folder(folder: str | os.PathLike[str], what: str = "--out") -> None:
    """InputError unless ``folder`` is, or can be made, a folder this process can write to.

    Missing parents are created like ``mkdir -p`` would, a small file is written and everything
    made here is removed again: the file system is left as it was.
    """
    p = Path(folder)
    try:
        if p.exists() and not p.is_dir():
            raise InputError(f"{what}: {str(p)!r} is not allowed; it exists and is not a folder")
        try:
            missing = _missing(p)
        except InputError as exc:
            raise InputError(f"{what}: {str(p)!r} is not allowed; {exc}") from None
        made: list[Path] = []
        try:
            for d in reversed(missing):
                d.mkdir()
                made.insert(0, d)
            fd, probe = tempfile.mkstemp(dir=p, prefix=".ddrobot-probe-", suffix=".tmp")
            try:
                os.write(fd, b"\0" * 4096)
                os.fsync(fd)
            finally:
                os.close(fd)
                os.unlink(probe)
        finally:
            _remove_empty(made)
    except OSError as exc:
        raise InputError(f"{what}: {str(p)!r} is not a folder that can be written ({_reason(exc)})") from None


@contextmanager
def writing(folder: str | os.PathLike[str], what: str = "--out") -> Iterator[Path]:
    """Write into ``folder`` inside the ``with`` block: an OSError (e.g. a full disk) becomes an
    InputError naming ``what``; on any error the folders made here that are still empty are removed."""
    p = Path(folder)
    try:
        missing = _missing(p)
    except (InputError, OSError) as exc:
        raise InputError(f"{what}: {str(p)!r} is not allowed; {exc}") from None
    try:
        yield p
    except OSError as exc:
        _remove_empty(missing)
        if not _output_error(exc, p):
            raise
        where = f" {str(exc.filename)!r}" if exc.filename else f" into {str(p)!r}"
        raise InputError(f"{what}: cannot write{where} ({_reason(exc)})") from None
    except BaseException:
        _remove_empty(missing)
        raise


_DISK_ERRORS = {  # full, read-only, forbidden, not a folder
    errno.ENOSPC, errno.EDQUOT, errno.EROFS,
    errno.EACCES, errno.EPERM, errno.ENOTDIR, errno.EISDIR,
}


def _output_error(exc: OSError, folder: Path) -> bool:
    """True when ``exc`` is about writing into ``folder`` (not some other OSError of the command)."""
    if exc.errno in _DISK_ERRORS:
        return True
    if exc.filename:
        try:
            return Path(os.fsdecode(exc.filename)).absolute().is_relative_to(folder.absolute())
        except (TypeError, ValueError):
            return False
    text = str(exc)  # pyarrow's OSErrors carry no errno
    return any(os.strerror(code) in text for code in _DISK_ERRORS)
