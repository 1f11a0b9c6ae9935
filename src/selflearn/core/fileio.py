"""Input and output paths checked before any work starts, outputs that never land on another run's files,
one writer per output at a time, and writes that are atomic.

* :func:`check_output_file` / :func:`check_output_dir`: called by a command before it computes
  anything; a path that cannot be written is one :class:`~selflearn.core.errors.UserError`: a missing or
  read-only parent, a folder where a file is wanted (or the other way round), a name that is not UTF-8
  text, a name too long for the file system (with room for the temporary file and the lock written
  beside it), a symbolic link loop.
* :func:`claim_output` (the rule every command that writes follows, through :func:`check_output`): an
  output lands on nobody else's files. A folder that holds another kind of selflearn output (a PGP model
  where a Part A checkpoint is to go, ...) is refused always; one that holds an output of the same kind,
  or any file the command would write, is refused unless it is the command's own (the run it continues,
  the object's own save, an unfinished save nothing can load) or ``overwrite`` was asked for. A file
  output that exists is refused unless ``overwrite``; a file of a saved output's folder (a checkpoint's
  ``weights.safetensors``) is refused always. While the block runs, the output is locked
  (:func:`output_lock`: ``fcntl.flock`` on ``.NAME.lock`` beside it), so a second writer is refused in
  one line naming the first one's pid; the check is repeated under the lock. With ``keep_if``, a block
  that fails leaves what it wrote only when ``keep_if`` finds it usable (a loadable checkpoint): else
  every entry it added is removed, and the folder too when the block created it.
* Symbolic links: an output path that is a symbolic link is written *through*: the file or folder it
  points to gets the new content (its temporary file beside the target), the link itself stays. A link
  that points nowhere yet creates its target; a link loop is refused.
* Files are written with the user's umask (``0666 & ~umask``, as ``open(path, "w")`` would), never the
  0600 of ``mkstemp``'s temporaries; folders with ``0777 & ~umask``.
* :func:`check_input`: an input file or folder that is missing or of the other kind is one UserError
  naming what it is for and how to get one (:func:`not_there` words the why); :func:`as_path` refuses
  something that is not a path at all (``Agent.load(5)``).
* :func:`atomic_path`: ``with atomic_path(p) as tmp: write(tmp)`` writes a temporary file beside ``p``
  and renames it over ``p`` only when the write succeeded; on any failure (a full disk included) the
  temporary file is removed and ``p`` keeps its last good content. A full disk is one UserError.
* :func:`atomic_files`: the same for several files of one folder written together (a checkpoint):
  every file is written under a temporary name first, and only when all of them are written are they
  renamed into place, in the order given; on a failure no temporary file is left and the old files stay.
* :func:`replace_folder`: a folder copied into place whole (no file of the folder it replaces stays).
* :func:`write_npz`: a compressed ``.npz`` whose bytes depend on its arrays only (no timestamps).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import secrets
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from selflearn.core.errors import UserError

#: bytes a name needs beside it: temporaries ``.NAME.XXXXXXXX.tmp`` and the lock ``.NAME.lock``
NAME_ROOM = 14
#: bytes a folder output's path needs for the names written inside it (``/.memory.safetensors.XXXXXXXX.tmp``)
INNER_ROOM = 48
LOCK_SUFFIX = ".lock"


# ---- paths --------------------------------------------------------------------------------------------
def as_path(value: Any, what: str = "path") -> Path:
    """``value`` as a Path: a str, a bytes path or an ``os.PathLike``; anything else is one UserError."""
    if isinstance(value, Path):
        return value
    if isinstance(value, (str, os.PathLike)):
        value = os.fspath(value)
    if isinstance(value, bytes):
        value = os.fsdecode(value)
    if isinstance(value, str):
        return Path(value)
    text = repr(value)
    text = text if len(text) <= 40 else text[:40] + "..."
    raise UserError(f"{what} must be a path (a str or pathlib.Path), got {type(value).__name__} {text}")


def shown(path: str | Path) -> str:
    """A path in a message: quoted, with any byte that is not text escaped."""
    return repr(str(path))


def _umask() -> int:
    try:  # Linux says it without changing it (os.umask would, for every thread, for a moment)
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode a plain ``open(path, "w")`` gives now (0666 less the umask); mkstemp's own is 0600."""
    return 0o666 & ~_umask()


def folder_mode() -> int:
    return 0o777 & ~_umask()


def write_target(path: str | Path) -> Path:
    """Where a write to ``path`` goes: ``path`` itself, or, for a symbolic link, what it points to (outputs
    are written through links; the link stays)."""
    path = Path(path)
    return Path(os.path.realpath(path)) if os.path.islink(path) else path


def _temp_beside(directory: Path, name: str) -> Path:
    fd, tmp_name = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=directory)
    os.close(fd)
    os.chmod(tmp_name, file_mode())
    return Path(tmp_name)


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.exists(p):   # False for a name too long as well (Path.exists raises there)
        if p.parent == p:
            break
        p = p.parent
    return p


def _limit(base: Path, name: str, default: int) -> int:
    try:
        return int(os.pathconf(base if base.is_dir() else base.parent, name))
    except (OSError, ValueError):
        return default


def _check_path(path: Path, what: str, folder: bool) -> Path:
    """Refuse a path no output can be written at: a name that is not UTF-8 text or holds a NUL, a name too
    long for the file system, a symbolic link loop. Returns :func:`write_target`."""
    text = str(path)
    if "\x00" in text:
        raise UserError(f"{what} {shown(path)} holds a NUL character, which no file name can; choose another name")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise UserError(f"{what} {shown(path)} is not UTF-8 text (its name holds bytes that are not); selflearn "
                        f"names its outputs in messages and in the files it writes, so choose a UTF-8 name") from None
    try:
        os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise UserError(f"{what} {shown(path)} goes through a symbolic link loop (a link that leads back to "
                            f"itself); remove or fix the link, or choose another path") from None
        if exc.errno not in (errno.ENOENT, errno.ENOTDIR, errno.ENAMETOOLONG, errno.EACCES):
            raise UserError(f"{what} {shown(path)} cannot be used ({exc.strerror}); choose another path") from None
    target = write_target(path)
    base = _nearest_existing(target.parent if target.parent != target else target)
    name_max = _limit(base, "PC_NAME_MAX", 255)
    for part in target.parts[1:] if target.is_absolute() else target.parts:
        size = len(os.fsencode(part))
        if size > name_max:
            raise UserError(f"{what} {shown(path)} has a name of {size} bytes ({part[:24]!r}...), longer than the "
                            f"{name_max} the file system allows; choose a shorter name")
    size = len(os.fsencode(target.name))
    if size + NAME_ROOM > name_max:
        raise UserError(f"{what} {shown(path)} has a name of {size} bytes; the file system allows {name_max}, and "
                        f"selflearn writes its temporary file and lock beside it under names {NAME_ROOM} bytes longer: "
                        f"choose a name of at most {name_max - NAME_ROOM} bytes")
    path_max = _limit(base, "PC_PATH_MAX", 4096)
    room = NAME_ROOM + (INNER_ROOM if folder else 0)
    size = len(os.fsencode(str(target)))
    if size + room > path_max:
        raise UserError(f"{what} {shown(path)} is a path of {size} bytes; the file system allows {path_max} in all, "
                        f"with room for the names selflearn writes there: choose a shorter path")
    return target


def _check_creatable_dir(path: Path, what: str, shown_as: Path | None = None) -> None:
    base = _nearest_existing(path)
    path = shown_as if shown_as is not None else path
    if base.exists() and not base.is_dir():
        raise UserError(f"{what} {shown(path)} cannot be created: {shown(base)} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UserError(f"{what} {shown(path)} is not writable (no write permission in {shown(base)}); choose another path")
    try:  # /proc and friends say writable but refuse files: try it
        fd, probe = tempfile.mkstemp(prefix=".selflearn-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"{what} {shown(path)} is not writable ({exc.strerror or exc}); choose another path") from None


def check_output_file(path: str | Path, what: str = "output file", *, overwrite: bool = True) -> Path:
    """Refuse a file path that cannot be written (see the module docstring); returns it as a Path. Nothing
    is created. ``overwrite=False``: an existing file is refused too."""
    path = as_path(path, what)
    target = _check_path(path, what, folder=False)
    if target.is_dir():
        raise UserError(f"{what} {shown(path)} is a folder; give a file path")
    if target.exists() and not overwrite:
        raise UserError(f"{what} {shown(path)} already exists; choose another path or remove it")
    if target.exists() and not os.access(target, os.W_OK):
        raise UserError(f"{what} {shown(path)} is not writable; choose another path")
    _check_creatable_dir(target.parent, what, path)
    return path


def check_output_dir(path: str | Path, what: str = "output folder") -> Path:
    """Refuse a folder path that cannot be created or written (see the module docstring); returns it as a
    Path. Nothing is created."""
    path = as_path(path, what)
    target = _check_path(path, what, folder=True)
    if target.exists() and not target.is_dir():
        raise UserError(f"{what} {shown(path)} is a file, not a folder; give a folder path (it is created if missing)")
    _check_creatable_dir(target, what, path)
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
    path = as_path(path, what)
    if not (path.is_dir() if want == "folder" else path.is_file()):
        raise UserError(f"{what} {shown(path)} {not_there(path, want)}; {fix}")
    return path


# ---- what an output path holds ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Kind:
    """A kind of output: its name in messages (with its article) and the names it writes in its folder."""

    name: str
    files: tuple[str, ...] = ()


PART_A_FILES = ("config.json", "state.json", "weights.safetensors", "memory.safetensors")
PART_A = Kind("a Part A checkpoint", PART_A_FILES + ("metrics.csv", "tensorboard"))
PGP_MODEL = Kind("a PGP model", ("config.json", "model.safetensors", "curve.json", "training_curve.png"))
PGP_MODELS = Kind("a folder of PGP models", ("pgp", "sf-pgp", "igp"))
AUTO_RUN = Kind("a selflearn auto run's folder", ("auto.sqlite", "runs", "final", "final-best", "report.md",
                                                  "learning_curves.png"))
FRAMES = Kind("a folder of selflearn play's frames", ("episode.gif", "frame_000.png", "frames.txt"))
ONNX_FILE = Kind("an ONNX file")
DATASET = Kind("a PGP dataset")
PGP_TAG = "selflearn.pgp.checkpoint/"  # the start of a PGP model's config.json "format"


@dataclass(frozen=True)
class Found:
    kind: Kind
    words: str   # what is there, for a message: "a checkpoint at episode 3", "a PGP model (igp)", ...


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _pgp_model(folder: Path) -> Found | None:
    config = _json(folder / "config.json")
    pgp = isinstance(config, dict) and str(config.get("format", "")).startswith(PGP_TAG)
    if not (pgp or (folder / "model.safetensors").exists()):
        return None
    method = config.get("method") if isinstance(config, dict) else None
    return Found(PGP_MODEL, f"a PGP model ({method})" if isinstance(method, str) else "a PGP model")


def found(path: str | Path) -> Found | None:
    """The selflearn output the folder ``path`` holds (None: none, or not a folder). A Part A checkpoint is
    any of its four files (``PART_A_FILES``); a PGP model its PGP config.json or model.safetensors."""
    folder = write_target(Path(path))
    try:
        if not folder.is_dir():
            return None
        model = _pgp_model(folder)
        if model is not None:
            return model
        if any(os.path.lexists(folder / name) for name in PART_A_FILES):
            state = _json(folder / "state.json")
            episode = state.get("episode") if isinstance(state, dict) else None
            if isinstance(episode, int) and not isinstance(episode, bool):
                return Found(PART_A, f"a checkpoint at episode {episode}")
            return Found(PART_A, "a checkpoint")
        models = [name for name in PGP_MODELS.files if (folder / name).is_dir() and _pgp_model(folder / name)]
        if models:
            return Found(PGP_MODELS, f"PGP models ({', '.join(models)})")
        if (folder / "auto.sqlite").exists():
            return Found(AUTO_RUN, "a selflearn auto run (auto.sqlite)")
        if any((folder / name).exists() for name in FRAMES.files):
            return Found(FRAMES, "frames of selflearn play")
    except OSError:
        return None
    return None


def _is_own(own: bool | Callable[[], bool]) -> bool:
    return bool(own()) if callable(own) else bool(own)


def check_output(path: str | Path, what: str, kind: Kind, *, want: str = "folder",
                 own: bool | Callable[[], bool] = False, overwrite: bool = False, fix: str = "",
                 beside: Mapping[str, str] | None = None) -> Path:
    """The rule of every command that writes: its output lands on nobody else's files. Refuses (one
    UserError) a path that cannot be written (:func:`check_output_dir` / :func:`check_output_file`), and:

    * ``want="folder"``: a folder holding another kind of selflearn output (:func:`found`), always; a
      folder holding an output of ``kind``, or any of the names ``kind`` writes there, unless ``own``
      (a bool, or a function asked now: the command's own output, which it continues or rewrites) or
      ``overwrite``. ``fix`` follows "already holds ..." in that message.
    * ``want="file"``: a file of a saved output's folder (a checkpoint's ``weights.safetensors``),
      always; an existing file unless ``own`` or ``overwrite`` (``fix`` follows "already exists").
    * ``beside``: ``{suffix: what it holds}`` of folders the command keeps beside the output
      (``OUT.parts``): each must be a folder or absent.

    An output another process is writing now (:func:`output_lock`) is refused first, naming its pid.
    Returns ``path`` as a Path; nothing is created."""
    path = as_path(path, what)
    _refuse_if_busy(path, what)
    if want == "folder":
        check_output_dir(path, what)
        target = write_target(path)
        there = found(target)
        if there is not None and there.kind != kind:
            raise UserError(f"{what} {shown(path)} holds {there.words}, not {kind.name}: writing here would mix the "
                            f"two; give another folder")
        if not (overwrite or _is_own(own)):
            if there is not None:
                raise UserError(f"{what} {shown(path)} already holds {there.words}"
                                + (fix or "; give another folder (or delete this one to start again)"))
            clash = [name for name in kind.files if os.path.lexists(target / name)]
            if clash:
                raise UserError(f"{what} {shown(path)} already holds {clash[0]}, which writing {kind.name} there "
                                f"would replace; give another folder (or move {clash[0]} away)")
    else:
        check_output_file(path, what)
        target = write_target(path)
        there = found(target.parent)
        if there is not None and target.name in there.kind.files:
            raise UserError(f"{what} {shown(path)} is one of the files of {there.words} in {shown(target.parent)}: "
                            f"writing {kind.name} there would break it; choose a path outside that folder's files")
        if os.path.lexists(target) and not (overwrite or _is_own(own)):
            raise UserError(f"{what} {shown(path)} already exists" + (fix or "; choose another path or remove it"))
    for suffix, holds in (beside or {}).items():
        side = target.with_name(target.name + suffix)
        if os.path.lexists(side) and not side.is_dir():
            raise UserError(f"{shown(side)}, the folder beside {what} {shown(path)} where {holds} are kept, is a "
                            f"file, not a folder; move it away or choose another {what}")
    return path


# ---- one writer per output -----------------------------------------------------------------------------
_HELD: dict[str, list[int]] = {}  # lock file -> [its descriptor, how many blocks of this process hold it]


def lock_path(path: str | Path) -> Path:
    """The lock file of the output ``path``: ``.NAME.lock`` beside what it writes to."""
    target = write_target(Path(path))
    return target.with_name(f".{target.name}{LOCK_SUFFIX}")


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 64, 0).decode(errors="replace").strip()
    except OSError:
        text = ""
    return f" (pid {text})" if text.isdigit() else ""


def _busy_message(path: Path, what: str, holder: str) -> str:
    return (f"{what} {shown(path)} is being written by another process{holder}; wait for it to end, or choose "
            f"another path")


def _refuse_if_busy(path: Path, what: str) -> None:
    """Refuse ``path`` when another process holds its lock now (looked at without creating anything)."""
    try:
        lock = lock_path(path)
        if os.path.abspath(lock) in _HELD:
            return
        fd = os.open(lock, os.O_RDONLY | os.O_CLOEXEC)
    except (OSError, ValueError):
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise UserError(_busy_message(path, what, _holder(fd))) from None
    finally:
        os.close(fd)


def _flock_soon(fd: int, tries: int = 5, pause_s: float = 0.05) -> None:
    """``flock(LOCK_EX | LOCK_NB)``, tried a few times over a quarter of a second: another command's
    :func:`_refuse_if_busy` holds a shared lock for an instant while it looks."""
    import time

    for i in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN) or i == tries - 1:
                raise
            time.sleep(pause_s)


def _acquire(lock: Path, path: Path, what: str) -> int | None:
    for _ in range(100):
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as exc:
            raise UserError(f"{what} {shown(path)}: its lock file {shown(lock)} cannot be created "
                            f"({exc.strerror}); choose another path") from None
        try:
            _flock_soon(fd)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                holder = _holder(fd)
                os.close(fd)
                raise UserError(_busy_message(path, what, holder)) from None
            os.close(fd)   # a file system without locks (some network mounts): write unlocked, as before
            return None
        mine = os.fstat(fd)
        try:
            now = os.stat(lock)
        except FileNotFoundError:
            now = None
        if now is not None and (now.st_ino, now.st_dev) == (mine.st_ino, mine.st_dev):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd
        os.close(fd)   # the writer before us removed that file as it ended: lock the one there now
    raise UserError(f"{what} {shown(path)}: its lock file {shown(lock)} keeps changing; choose another path")


@contextmanager
def output_lock(path: str | Path, what: str = "output") -> Iterator[None]:
    """Hold the output ``path`` alone for the block: an exclusive ``fcntl.flock`` on ``.NAME.lock`` beside
    it (beside the target of a link), with this process's pid in it; a second process is refused at once
    in one UserError naming the first one's pid. The lock goes with the process (a killed run leaves no
    stale lock); the file is removed when the block ends. A block of this process that holds it already
    holds it again."""
    path = as_path(path, what)
    lock = lock_path(path)
    created = _make_parents(lock.parent)
    key = os.path.abspath(lock)
    try:
        if key in _HELD:
            _HELD[key][1] += 1
            try:
                yield
            finally:
                _HELD[key][1] -= 1
            return
        fd = _acquire(lock, path, what)
        if fd is None:
            yield
            return
        _HELD[key] = [fd, 1]
        try:
            yield
        finally:
            del _HELD[key]
            try:
                mine, now = os.fstat(fd), os.stat(lock)
                if (now.st_ino, now.st_dev) == (mine.st_ino, mine.st_dev):
                    os.unlink(lock)
            except OSError:
                pass
            os.close(fd)
    finally:
        _remove_empty(created)


def _make_parents(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; returns those it created, innermost first."""
    missing = []
    p = folder
    while not p.exists() and p.parent != p:
        missing.append(p)
        p = p.parent
    folder.mkdir(parents=True, exist_ok=True)
    return missing


def _remove_empty(folders: Iterable[Path]) -> None:
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            return


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            path.unlink()
        except OSError:
            pass


@contextmanager
def claim_output(path: str | Path, what: str, kind: Kind, *, want: str = "folder",
                 own: bool | Callable[[], bool] = False, overwrite: bool = False, fix: str = "",
                 beside: Mapping[str, str] | None = None,
                 keep_if: Callable[[Path], bool] | None = None) -> Iterator[Path]:
    """The one way a command writes an output: :func:`check_output` (the rule: nobody else's files), then
    the output held alone (:func:`output_lock`) while the block runs, the check repeated under the lock
    (the loser of a race between two writers is refused too). ``keep_if``: when the block fails (any
    exception, Ctrl-C too) and ``keep_if(path)`` is false (nothing usable there, e.g. no loadable
    checkpoint), every entry the block added to the folder is removed, and the folder itself and the
    parents it needed when they were created for it. Yields ``path`` as a Path."""
    path = check_output(path, what, kind, want=want, own=own, overwrite=overwrite, fix=fix, beside=beside)
    target = write_target(path)
    with output_lock(path, what):
        check_output(path, what, kind, want=want, own=own, overwrite=overwrite, fix=fix, beside=beside)
        if keep_if is None or want != "folder":
            yield path
            return
        before = set(os.listdir(target)) if target.is_dir() else None   # None: the block creates the folder
        try:
            yield path
        except BaseException:
            if not keep_if(path) and target.is_dir():
                if before is None:   # the parents made for it go with the lock, when empty
                    shutil.rmtree(target, ignore_errors=True)
                else:
                    for name in set(os.listdir(target)) - before:
                        _remove(target / name)
            raise


# ---- atomic writes -----------------------------------------------------------------------------------------
@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (beside its target when it is a link); renamed over it on success,
    removed on failure."""
    path = write_target(Path(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_beside(path.parent, path.name)
    try:
        yield tmp
        os.chmod(tmp, file_mode())  # a writer that recreated the file (safetensors does) may have made it 0600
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
    return UserError(f"no space left on the device while writing {shown(path)}; its last good version is kept")


@contextmanager
def atomic_files(directory: str | Path, names: Iterable[str]) -> Iterator[dict[str, Path]]:
    """``with atomic_files(d, ["a.json", "b.bin"]) as tmp: write(tmp["a.json"]); ...``: temporary paths in
    ``d``, renamed over ``d/name`` in the order of ``names`` once the block succeeds; removed on failure.
    A ``d/name`` that is a symbolic link is written through (its target replaced, the link kept)."""
    directory = Path(directory)
    names = list(names)
    directory.mkdir(parents=True, exist_ok=True)
    targets = {name: write_target(directory / name) for name in names}
    tmp: dict[str, Path] = {}
    try:
        for name in names:
            tmp[name] = _temp_beside(targets[name].parent, targets[name].name)
        yield tmp
        mode = file_mode()
        for name in names:
            os.chmod(tmp[name], mode)
            os.replace(tmp[name], targets[name])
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


def replace_folder(source: str | Path, destination: str | Path) -> Path:
    """Copy the folder ``source`` to ``destination`` as one step: copied beside it under a temporary name,
    then renamed into place, an existing ``destination`` replaced whole (no file of it stays beside the
    new ones). A ``destination`` that is a link: the folder it points to is replaced, the link stays."""
    destination = Path(destination)
    target = write_target(destination)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    old = target.with_name(f".{target.name}.{secrets.token_hex(4)}.old")
    try:
        shutil.copytree(source, tmp, dirs_exist_ok=True)
        os.chmod(tmp, folder_mode())  # mkdtemp's is 0700
        if target.exists():
            os.rename(target, old)
            try:
                os.rename(tmp, target)
            except OSError:
                os.rename(old, target)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return destination


#: the date of every entry of a :func:`write_npz` file: the zip format's first (no wall clock in the bytes)
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_npz(path: str | Path, arrays: Mapping[str, Any]) -> Path:
    """Write ``arrays`` as one compressed ``.npz`` (what ``numpy.savez_compressed`` writes, read by
    ``numpy.load``) atomically, its bytes a function of the arrays alone: the same arrays give the same
    file byte for byte (numpy's own dates every entry with the wall clock)."""
    import numpy as np

    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with z.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    return Path(path)


__all__ = ["AUTO_RUN", "DATASET", "FRAMES", "Found", "Kind", "ONNX_FILE", "PART_A", "PART_A_FILES", "PGP_MODEL",
           "PGP_MODELS", "as_path", "atomic_files", "atomic_path", "atomic_write_bytes", "atomic_write_text",
           "check_input", "check_output", "check_output_dir", "check_output_file", "claim_output", "file_mode",
           "found", "lock_path", "not_there", "output_lock", "replace_folder", "shown", "write_npz", "write_target"]
