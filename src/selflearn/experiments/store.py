"""Results store: one embedded SQLite file, one row per finished job, keyed by the hash of its config.

Each finished job is written in its own transaction, so a crash or Ctrl-C loses nothing that had
finished, and a rerun of the same grid skips what is already stored. Only the driver writes; workers
return their results to it. Reports and plots read the store; nothing in them is typed in.
"""

from __future__ import annotations

import csv
import hashlib
import json
import sqlite3
import time
from pathlib import Path
from typing import Any

SCHEMA = """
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
"""


def config_key(config: dict[str, Any]) -> str:
    """Stable identity of a job: SHA-256 of its canonical JSON (sorted keys, no whitespace)."""
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:32]


class ResultsStore:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=30.0)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(SCHEMA)
        self.db.commit()

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "ResultsStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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
        """Record one finished job (ok when ``error`` is None) in its own transaction; returns its key."""
        key = config_key(config)
        status = "ok" if error is None else "failed"
        with self.db:  # one transaction
            self.db.execute(
                "INSERT OR REPLACE INTO runs (key, kind, config, status, result, error, seconds, finished_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (key, kind, json.dumps(config, sort_keys=True, default=str),
                 status, None if result is None else json.dumps(result, default=_jsonable), error, seconds, time.time()),
            )
        return key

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
        for key, k, config, st, result, error, seconds in cur:
            out.append(dict(key=key, kind=k, config=json.loads(config), status=st,
                            result=None if result is None else json.loads(result), error=error, seconds=seconds))
        return out

    def count(self, kind: str | None = None) -> int:
        if kind is None:
            return self.db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
        return self.db.execute("SELECT COUNT(*) FROM runs WHERE kind = ?", (kind,)).fetchone()[0]

    def export_csv(self, path: str | Path, kind: str | None = None) -> Path:
        """Flatten configs and scalar results into one CSV (lists and dicts stay JSON strings)."""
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
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as f:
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
