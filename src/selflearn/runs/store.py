"""Results store: one embedded SQLite file, one row per finished job, keyed by the hash of its config.

Each finished job is written in its own transaction, so a crash or Ctrl-C loses nothing that had
finished, and a rerun of the same grid skips what is already stored. Only drivers write; workers
return their results to them. Reports and plots read the store; nothing in them is typed in.

**A store is recognised by its schema.** Its ``selflearn_meta`` table names the format
(``selflearn.results``) and the schema version (:data:`SCHEMA_VERSION`). An existing file is first
opened read-only and checked: a file that is not SQLite, a truncated or damaged database, a SQLite
database of some other program, or a store of a newer version is refused with one
:class:`~selflearn.core.errors.UserError` and left byte for byte as it was. (A store of the first version,
which had the ``runs`` table alone, is recognised by that table's exact columns and upgraded in place.)

**Leases.** Several drivers may share one store (two ``selflearn evaluate`` runs of overlapping grids).
Before a driver computes a job it takes a *lease* on the job's key: a ``leases`` row naming the owner
(host, pid, a random id) and an expiry time that a background thread renews while the driver lives.
Another driver finds the lease, skips the job, and later waits for its row to appear. A lease whose
expiry has passed, or whose owner is a dead process on this host, is reclaimed: the job is run again.
Finishing a job writes its row and drops its lease in one transaction.
"""

from __future__ import annotations

import csv
import json
import os
import socket
import sqlite3
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from selflearn.core.errors import UserError
from selflearn.core.keys import config_key  # the rows' key; imported from here by the grids and reports

FORMAT_NAME = "selflearn.results"
SCHEMA_VERSION = 2
LEASE_SECONDS = 60.0  # a lease not renewed for this long is taken over; renewed every LEASE_SECONDS / 4
SQLITE_MAGIC = b"SQLite format 3\x00"

SCHEMA = f"""
BEGIN IMMEDIATE;
CREATE TABLE IF NOT EXISTS selflearn_meta (
    name  TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
INSERT OR IGNORE INTO selflearn_meta (name, value) VALUES ('format', '{FORMAT_NAME}');
INSERT OR REPLACE INTO selflearn_meta (name, value) VALUES ('version', '{SCHEMA_VERSION}');
CREATE TABLE IF NOT EXISTS runs (
    key         TEXT PRIMARY KEY,
    kind        TEXT NOT NULL,
    config      TEXT NOT NULL,
    status      TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    result      TEXT,
    error       TEXT,
    seconds     REAL,
    finished_at REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS runs_kind ON runs (kind);
CREATE TABLE IF NOT EXISTS leases (
    key         TEXT PRIMARY KEY,
    kind        TEXT NOT NULL,
    owner       TEXT NOT NULL,
    host        TEXT NOT NULL,
    pid         INTEGER NOT NULL,
    acquired_at REAL NOT NULL,
    expires_at  REAL NOT NULL
);
COMMIT;
"""
RUNS_COLUMNS = ("key", "kind", "config", "status", "result", "error", "seconds", "finished_at")
_OWN_TABLES = {"selflearn_meta", "runs", "leases"}


# ---- recognising a store ------------------------------------------------------------------------------
def _refuse(path: Path, why: str) -> UserError:
    return UserError(f"{str(path)!r} is not a selflearn results store ({why}); it was left unchanged; "
                     f"pass a store written by selflearn or a new file path")


def _header_size_ok(path: Path, header: bytes) -> bool:
    """The database size in pages recorded in the header fits the file (a truncated copy does not)."""
    page_size = int.from_bytes(header[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    pages = int.from_bytes(header[28:32], "big")
    valid_for, change = header[92:96], header[24:28]
    if pages == 0 or valid_for != change:  # the count is only trusted when it is current (SQLite's own rule)
        return True
    return path.stat().st_size >= page_size * pages


def inspect_store(path: str | Path) -> int | None:
    """Check an existing store without changing a byte of it; returns its schema version, 0 for a file that
    holds nothing yet (empty, or a SQLite database without tables: a store being created), or None when
    ``path`` does not exist. Anything else is one UserError."""
    path = Path(path)
    if not path.exists():
        return None
    if path.is_dir():
        raise UserError(f"results store {str(path)!r} is a folder; give the path of a .sqlite file")
    try:
        with path.open("rb") as f:
            header = f.read(100)
    except OSError as exc:
        raise UserError(f"results store {str(path)!r} cannot be read ({exc.strerror or exc})") from None
    if len(header) == 0:
        return 0
    if not header.startswith(SQLITE_MAGIC):
        raise _refuse(path, "the file is not a SQLite database")
    if len(header) < 100 or not _header_size_ok(path, header):
        raise _refuse(path, "the SQLite file is truncated")
    # 1. the tables in the main file, read as an immutable file: creates nothing beside it (no -wal, -shm)
    main_tables = _tables(path, "immutable=1")
    if main_tables and not main_tables & _OWN_TABLES:
        raise _refuse(path, f"it is a SQLite database of another program, with tables: {_shown(main_tables)}")
    # 2. ours (or being created): read it whole. With no -wal file beside it no driver has it open and the main
    # file is all there is: read it as immutable again (nothing created); else read-only through the WAL
    # (which also sees the changes a running driver has not merged into the main file yet)
    in_use = Path(f"{path}-wal").exists()
    db = _connect(path, "mode=ro" if in_use else "immutable=1")
    try:
        try:
            check = db.execute("PRAGMA quick_check").fetchone()
            if check is None or check[0] != "ok":
                raise _refuse(path, "the SQLite file is damaged or truncated")
            tables = _table_names(db)
            if "selflearn_meta" in tables:
                meta = dict(db.execute("SELECT name, value FROM selflearn_meta").fetchall())
                if meta.get("format") != FORMAT_NAME:
                    raise _refuse(path, f"its selflearn_meta table names format {meta.get('format')!r}")
                try:
                    version = int(meta.get("version", ""))
                except ValueError:
                    raise _refuse(path, f"its schema version {meta.get('version')!r} is not a number") from None
                if version > SCHEMA_VERSION:
                    raise UserError(f"results store {str(path)!r} has schema version {version}, newer than this "
                                    f"selflearn's {SCHEMA_VERSION}; use a newer selflearn or another store")
                missing = {"runs", "leases"} - tables
                if missing:
                    raise _refuse(path, f"it lacks the table(s) {', '.join(sorted(missing))}")
                return version
            columns = tuple(r[1] for r in db.execute("PRAGMA table_info(runs)")) if "runs" in tables else ()
            if tables == {"runs"} and columns == RUNS_COLUMNS:
                return 1  # the first schema: the runs table alone
            if not tables:
                return 0
            raise _refuse(path, f"it is a SQLite database of another program, with tables: {_shown(tables)}")
        except sqlite3.DatabaseError as exc:
            raise _refuse(path, f"SQLite cannot read it: {exc}") from None
    finally:
        db.close()


def _connect(path: Path, mode: str) -> sqlite3.Connection:
    try:
        return sqlite3.connect(path.resolve().as_uri() + "?" + mode, uri=True, timeout=30.0)
    except sqlite3.Error as exc:
        raise _refuse(path, f"SQLite cannot open it: {exc}") from None


def _table_names(db: sqlite3.Connection) -> set[str]:
    return {name for (name,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
            if not name.startswith("sqlite_")}


def _tables(path: Path, mode: str) -> set[str]:
    db = _connect(path, mode)
    try:
        return _table_names(db)
    except sqlite3.DatabaseError as exc:
        raise _refuse(path, f"SQLite cannot read it: {exc}") from None
    finally:
        db.close()


def _shown(tables: set[str]) -> str:
    return ", ".join(sorted(tables)[:5]) + (", ..." if len(tables) > 5 else "")


def check_store(path: str | Path, *, must_exist: bool = False) -> Path:
    """Refuse, before any work, a store path that could not be used: an existing file that is not a store
    (see :func:`inspect_store`), or a new path that cannot be created. Creates and changes nothing."""
    from selflearn.core.fileio import check_output_file

    path = Path(path)
    version = inspect_store(path)
    if not version and must_exist:
        raise UserError(f"results store {str(path)!r} " + ("does not exist" if version is None else "is empty")
                        + "; give the store a run wrote")
    if version is None:
        check_output_file(path, "results store")
    elif not os.access(path, os.W_OK) and not must_exist:
        raise UserError(f"results store {str(path)!r} is not writable; choose another path")
    return path


# ---- leases -----------------------------------------------------------------------------------------
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    try:  # a zombie (dead, not yet reaped) holds no lease either
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


@dataclass(frozen=True)
class LeaseHolder:
    """Who computes a job right now: another driver's host and pid, and when its lease runs out."""
    host: str
    pid: int
    expires_at: float

    def describe(self) -> str:
        return f"pid {self.pid} on {self.host}"


@dataclass(frozen=True)
class LeaseResult:
    """The answer of :meth:`ResultsStore.try_lease`: ``status`` is ``leased`` (this driver runs the job),
    ``finished`` (its ok row is stored) or ``busy`` (another live driver holds it: ``holder``)."""
    status: str
    holder: LeaseHolder | None = None
    reclaimed: bool = False  # the lease was taken over from a dead or silent owner


class LeaseKeeper:
    """A daemon thread that renews every lease of one store owner every ``ttl / 4`` seconds (own connection)."""

    def __init__(self, store: "ResultsStore", ttl: float = LEASE_SECONDS):
        self.path, self.owner, self.ttl = store.path, store.owner, float(ttl)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="selflearn-lease-keeper", daemon=True)

    def __enter__(self) -> "LeaseKeeper":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _run(self) -> None:
        db = sqlite3.connect(self.path, timeout=30.0)
        try:
            while not self._stop.wait(self.ttl / 4):
                try:
                    with db:
                        db.execute("UPDATE leases SET expires_at = ? WHERE owner = ?", (time.time() + self.ttl, self.owner))
                except sqlite3.Error:  # busy or full: try again at the next beat; expiry is generous
                    pass
        finally:
            db.close()


# ---- the store ----------------------------------------------------------------------------------------
class ResultsStore:
    """``ResultsStore(path)`` opens or creates a store; ``readonly=True`` opens an existing one for reading
    (nothing is written, the file must exist). An unusable path or file is one UserError."""

    def __init__(self, path: str | Path, *, readonly: bool = False):
        self.path = Path(path)
        self.readonly = readonly
        self.host = socket.gethostname()
        self.owner = f"{self.host}:{os.getpid()}:{uuid.uuid4().hex[:12]}"
        version = inspect_store(self.path)
        if readonly:
            if not version:
                raise UserError(f"results store {str(self.path)!r} " + ("does not exist" if version is None else "is empty")
                                + "; give the store a run wrote")
            # as ``inspect_store``: with no -wal beside it no driver has the store open, so it is read as an
            # immutable file and nothing is created beside it (a mode=ro reader of a WAL database leaves -shm
            # and -wal files behind); else read-only through the WAL, which sees a running driver's changes
            in_use = Path(f"{self.path}-wal").exists()
            self.db = _connect(self.path, "mode=ro" if in_use else "immutable=1")
            self.version = version
            return
        if version is None:
            from selflearn.core.fileio import check_output_file

            check_output_file(self.path, "results store")
            self.path.parent.mkdir(parents=True, exist_ok=True)
        elif not os.access(self.path, os.W_OK):
            raise UserError(f"results store {str(self.path)!r} is not writable; choose another path")
        try:
            self.db = sqlite3.connect(self.path, timeout=30.0)
            if version != SCHEMA_VERSION:  # a new store, or a version-1 store upgraded (tables added, rows kept)
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.executescript(SCHEMA)
            self.db.execute("PRAGMA synchronous=NORMAL")  # per connection; opening writes nothing
        except sqlite3.OperationalError as exc:
            raise self._write_error(exc) from None
        self.version = SCHEMA_VERSION

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "ResultsStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write_error(self, exc: sqlite3.Error) -> UserError:
        text = str(exc)
        if "full" in text or getattr(exc, "sqlite_errorcode", None) == 13:  # SQLITE_FULL
            return UserError(f"no space left on the device while writing results store {str(self.path)!r}; "
                             f"every row finished before is kept; free space and rerun to continue")
        if "locked" in text:
            return UserError(f"results store {str(self.path)!r} stayed locked by another process for 30 s; "
                             f"rerun when the other run has finished writing")
        return UserError(f"results store {str(self.path)!r} cannot be written ({text}); check the file and its folder")

    def _writable(self) -> None:
        if self.readonly:
            raise UserError(f"results store {str(self.path)!r} was opened read-only; open it without readonly to write")

    def finished_keys(self, kind: str | None = None, include_failed: bool = False) -> set[str]:
        """Keys that need no rerun. Failed jobs are retried unless ``include_failed``."""
        where, args = ["1=1"], []
        if kind is not None:
            where.append("kind = ?")
            args.append(kind)
        if not include_failed:
            where.append("status = 'ok'")
        rows = self.db.execute(f"SELECT key FROM runs WHERE {' AND '.join(where)}", args)
        return {r[0] for r in rows}

    def put(self, kind: str, config: dict[str, Any], result: dict[str, Any] | None = None,
            error: str | None = None, seconds: float | None = None) -> str:
        """Record one finished job (ok when ``error`` is None) in its own transaction, dropping this
        driver's lease on it; returns its key."""
        self._writable()
        key = config_key(config)
        status = "ok" if error is None else "failed"
        try:
            with self.db:  # one transaction
                self.db.execute(
                    "INSERT OR REPLACE INTO runs (key, kind, config, status, result, error, seconds, finished_at) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (key, kind, json.dumps(config, sort_keys=True, default=str),
                     status, None if result is None else json.dumps(result, default=_jsonable), error, seconds, time.time()),
                )
                if self.version >= 2:
                    self.db.execute("DELETE FROM leases WHERE key = ? AND owner = ?", (key, self.owner))
        except sqlite3.OperationalError as exc:
            raise self._write_error(exc) from None
        return key

    # -- leases --------------------------------------------------------------------------------------
    def try_lease(self, kind: str, key: str, ttl: float = LEASE_SECONDS) -> LeaseResult:
        """Take the lease on ``key`` unless its ok row is stored or another live driver holds it; an expired
        lease, or one whose owner is a dead process on this host, is taken over (``reclaimed``)."""
        self._writable()
        now = time.time()
        reclaimed = False
        try:
            self.db.execute("BEGIN IMMEDIATE")  # one writer decides; the other waits for the answer
            try:
                if self.db.execute("SELECT 1 FROM runs WHERE key = ? AND status = 'ok'", (key,)).fetchone():
                    self.db.execute("COMMIT")
                    return LeaseResult("finished")
                row = self.db.execute("SELECT owner, host, pid, expires_at FROM leases WHERE key = ?", (key,)).fetchone()
                if row is not None and row[0] != self.owner:
                    owner, host, pid, expires_at = row
                    dead = expires_at < now or (host == self.host and not _pid_alive(int(pid)))
                    if not dead:
                        self.db.execute("COMMIT")
                        return LeaseResult("busy", LeaseHolder(host, int(pid), float(expires_at)))
                    reclaimed = True
                self.db.execute(
                    "INSERT OR REPLACE INTO leases (key, kind, owner, host, pid, acquired_at, expires_at) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)", (key, kind, self.owner, self.host, os.getpid(), now, now + ttl))
                self.db.execute("COMMIT")
            except BaseException:
                self.db.execute("ROLLBACK")
                raise
        except sqlite3.OperationalError as exc:
            raise self._write_error(exc) from None
        return LeaseResult("leased", reclaimed=reclaimed)

    def release_leases(self, keys: set[str] | None = None) -> None:
        """Drop this driver's leases (all of them, or those of ``keys``): the jobs were not finished."""
        if self.readonly or self.version < 2:
            return
        with self.db:
            if keys is None:
                self.db.execute("DELETE FROM leases WHERE owner = ?", (self.owner,))
            else:
                self.db.executemany("DELETE FROM leases WHERE key = ? AND owner = ?", [(k, self.owner) for k in keys])

    def leases(self, kind: str | None = None) -> list[dict[str, Any]]:
        """Every lease row (``key, kind, owner, host, pid, acquired_at, expires_at``)."""
        if self.version < 2:
            return []
        sql = "SELECT key, kind, owner, host, pid, acquired_at, expires_at FROM leases"
        cur = self.db.execute(sql + (" WHERE kind = ?" if kind is not None else ""), (kind,) if kind is not None else ())
        names = ("key", "kind", "owner", "host", "pid", "acquired_at", "expires_at")
        return [dict(zip(names, r)) for r in cur]

    # -- reading -------------------------------------------------------------------------------------
    def rows(self, kind: str | None = None, status: str | None = "ok") -> list[dict[str, Any]]:
        """Every stored job as ``{key, kind, config, status, result, error, seconds}`` (JSON decoded)."""
        where, args = ["1=1"], []
        if kind is not None:
            where.append("kind = ?")
            args.append(kind)
        if status is not None:
            where.append("status = ?")
            args.append(status)
        cur = self.db.execute(
            f"SELECT key, kind, config, status, result, error, seconds FROM runs WHERE {' AND '.join(where)} ORDER BY finished_at",
            args)
        out = []
        try:
            for key, k, config, st, result, error, seconds in cur:
                out.append(dict(key=key, kind=k, config=json.loads(config), status=st,
                                result=None if result is None else json.loads(result), error=error, seconds=seconds))
        except (sqlite3.DatabaseError, json.JSONDecodeError, TypeError) as exc:
            raise UserError(f"results store {str(self.path)!r} is damaged ({type(exc).__name__}: "
                            f"{str(exc).splitlines()[0][:100]}); restore it from a copy or start a new store") from None
        return out

    def count(self, kind: str | None = None) -> int:
        if kind is None:
            return self.db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
        return self.db.execute("SELECT COUNT(*) FROM runs WHERE kind = ?", (kind,)).fetchone()[0]

    def export_csv(self, path: str | Path, kind: str | None = None) -> Path:
        """Flatten configs and scalar results into one CSV (lists and dicts stay JSON strings); atomic."""
        from selflearn.core.fileio import atomic_path

        rows = self.rows(kind, status=None)
        flat = []
        for r in rows:
            d = {"key": r["key"], "kind": r["kind"], "status": r["status"], "seconds": r["seconds"], "error": r["error"]}
            d.update({f"config.{k}": _cell(v) for k, v in r["config"].items()})
            d.update({f"result.{k}": _cell(v) for k, v in (r["result"] or {}).items()})
            flat.append(d)
        columns: list[str] = []
        for d in flat:
            columns.extend(c for c in d if c not in columns)
        path = Path(path)
        with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns)
            writer.writeheader()
            writer.writerows(flat)
        return path


def _cell(v: Any) -> Any:
    return json.dumps(v) if isinstance(v, (list, dict)) else v


def _jsonable(v: Any) -> Any:
    try:
        import numpy as np

        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, np.ndarray):
            return v.tolist()
    except ImportError:  # pragma: no cover
        pass
    return str(v)


__all__ = ["FORMAT_NAME", "LEASE_SECONDS", "SCHEMA_VERSION", "LeaseHolder", "LeaseKeeper", "LeaseResult",
           "ResultsStore", "check_store", "config_key", "inspect_store"]
