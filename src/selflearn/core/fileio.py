"""Input and output paths checked before any work starts, and writes that are atomic.

* :func:`check_output_file` / :func:`check_output_dir`: called by a command before it computes
  anything; a path that cannot be written (a missing or read-only parent, a directory where a file is
  wanted, a file where a folder is wanted) is one :class:`~selflearn.core.errors.UserError`.
* :func:`check_input`: an input file or folder that is missing or of the other kind is one UserError
  naming what it is for and how to get one (:func:`not_there` words the why).
* :func:`atomic_path`: ``with atomic_path(p) as tmp: write(tmp)`` writes a temporary file beside ``p``
  and renames it over ``p`` only when the write succeeded; on any failure (a full disk included) the
  temporary file is removed and ``p`` keeps its last good content. A full disk is one UserError.
* :func:`atomic_files`: the same for several files of one folder written together (a checkpoint):
  every file is written under a temporary name first, and only when all of them are written are they
  renamed into place, in the order given; on a failure no temporary file is left and the old files stay.
"""

from __future__ import annotations

import errno
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

from selflearn.core.errors import UserError


def _file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give (0666 less the umask); mkstemp's own is 0600."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_FILE_MODE = _file_mode()  # read once, at import: os.umask is process-wide


def _temp_beside(directory: Path, name: str) -> Path:
    fd, tmp_name = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=directory)
    os.close(fd)
    os.chmod(tmp_name, _FILE_MODE)
    return Path(tmp_name)


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_creatable_dir(path: Path, what: str, shown: Path | None = None) -> None:
    base = _nearest_existing(path)
    path = shown if shown is not None else path
    if base.exists() and not base.is_dir():
        raise UserError(f"{what} {str(path)!r} cannot be created: {str(base)!r} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UserError(f"{what} {str(path)!r} is not writable (no write permission in {str(base)!r}); choose another path")
    try:  # /proc and friends say writable but refuse files: try it
        fd, probe = tempfile.mkstemp(prefix=".selflearn-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"{what} {str(path)!r} is not writable ({exc.strerror or exc}); choose another path") from None


def check_output_file(path: str | Path, what: str = "output file", *, overwrite: bool = True) -> Path:
    """Refuse a file path that cannot be written; returns it as a Path. Nothing is created."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{what} {str(path)!r} is a folder; give a file path")
    if path.exists() and not overwrite:
        raise UserError(f"{what} {str(path)!r} already exists; choose another path or remove it")
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{what} {str(path)!r} is not writable; choose another path")
    _check_creatable_dir(path.parent, what, path)
    return path


def not_there(path: str | Path, want: str = "file") -> str:
    """Why ``path`` is not the ``want`` ("file" or "folder") an input must be, in words for a message:
    "does not exist", "is a folder, not a file" or "is a file, not a folder"."""
    path = Path(path)
    if not path.exists():
        return "does not exist"
    return "is a folder, not a file" if path.is_dir() else "is a file, not a folder"


def check_input(path: str | Path, what: str, fix: str, want: str = "file") -> Path:
    """Refuse an input path that is not the ``want`` ("file" or "folder") it must be: one UserError
    "``what`` 'path' does not exist; ``fix``" (or "is a folder, not a file", ...). Returns it as a Path."""
    path = Path(path)
    if not (path.is_dir() if want == "folder" else path.is_file()):
        raise UserError(f"{what} {str(path)!r} {not_there(path, want)}; {fix}")
    return path


def check_output_dir(path: str | Path, what: str = "output folder") -> Path:
    """Refuse a folder path that cannot be created or written; returns it as a Path. Nothing is created."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{what} {str(path)!r} is a file; give a folder path")
    _check_creatable_dir(path, what)
    return path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path``; renamed over it on success, removed on failure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_beside(path.parent, path.name)
    try:
        yield tmp
        os.chmod(tmp, _FILE_MODE)  # a writer that recreated the file (safetensors does) may have made it 0600
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.errno == errno.ENOSPC:
            raise _no_space(path) from None
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _no_space(path: Path) -> UserError:
    return UserError(f"no space left on the device while writing {str(path)!r}; its last good version is kept")


@contextmanager
def atomic_files(directory: str | Path, names: Iterable[str]) -> Iterator[dict[str, Path]]:
    """``with atomic_files(d, ["a.json", "b.bin"]) as tmp: write(tmp["a.json"]); ...``: temporary paths in
    ``d``, renamed over ``d/name`` in the order of ``names`` once the block succeeds; removed on failure."""
    directory = Path(directory)
    names = list(names)
    directory.mkdir(parents=True, exist_ok=True)
    tmp: dict[str, Path] = {}
    try:
        for name in names:
            tmp[name] = _temp_beside(directory, name)
        yield tmp
        for name in names:
            os.chmod(tmp[name], _FILE_MODE)
            os.replace(tmp[name], directory / name)
    except OSError as exc:
        for path in tmp.values():
            path.unlink(missing_ok=True)
        if exc.errno == errno.ENOSPC:
            raise _no_space(directory) from None
        raise
    except BaseException:
        for path in tmp.values():
            path.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


__all__ = ["atomic_files", "atomic_path", "atomic_write_bytes", "atomic_write_text", "check_output_dir", "check_output_file"]
