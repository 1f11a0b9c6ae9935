"""Results store: keys are stable config hashes, one row per key, failed rows kept with their error, CSV export."""

import csv
import json
import sqlite3

import numpy as np
import pytest

from selflearn.runs.store import ResultsStore, config_key


def test_config_key_ignores_key_order_and_sees_every_value():
    a = {"method": "dqn", "batch": 32, "seed": 0, "nested": {"x": 1, "y": 2}}
    b = {"seed": 0, "nested": {"y": 2, "x": 1}, "batch": 32, "method": "dqn"}
    assert config_key(a) == config_key(b)
    assert len(config_key(a)) == 32
    for change in ({"batch": 64}, {"seed": 1}, {"nested": {"x": 1, "y": 3}}, {"extra": None}):
        assert config_key({**a, **change}) != config_key(a), change


def test_put_is_one_row_per_key_and_round_trips(tmp_path):
    path = tmp_path / "sub" / "results.sqlite"
    with ResultsStore(path) as store:
        key = store.put("partA", {"x": 1}, {"y": 1.5, "curve": [1, 2]}, seconds=0.25)
        assert key == config_key({"x": 1})
        store.put("partA", {"x": 1}, {"y": 2.5, "curve": [3]}, seconds=0.5)  # same cell again: replaces
        store.put("partA", {"x": 2}, {"y": np.float32(4.0), "arr": np.arange(3)})
        store.put("other", {"x": 3}, {"y": 9})
        assert store.count() == 3 and store.count("partA") == 2
        rows = {r["config"]["x"]: r for r in store.rows("partA")}
        assert rows[1]["result"] == {"y": 2.5, "curve": [3]} and rows[1]["seconds"] == 0.5
        assert rows[2]["result"] == {"y": 4.0, "arr": [0, 1, 2]}  # numpy values stored as JSON numbers
    # a fresh connection (another process, after a crash) sees exactly the committed rows
    db = sqlite3.connect(path)
    assert db.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 3
    assert db.execute("SELECT COUNT(DISTINCT key) FROM runs").fetchone()[0] == 3
    db.close()


def test_failed_rows_keep_the_error_and_are_retried(tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.put("g", {"x": 1}, {"y": 1})
        bad = store.put("g", {"x": 2}, None, error="ValueError: boom\ntraceback...")
        assert store.finished_keys("g") == {config_key({"x": 1})}
        assert store.finished_keys("g", include_failed=True) == {config_key({"x": 1}), bad}
        assert store.finished_keys("other") == set()
        failed = store.rows("g", status="failed")
        assert len(failed) == 1 and failed[0]["error"].startswith("ValueError: boom") and failed[0]["result"] is None
        assert len(store.rows("g")) == 1 and len(store.rows("g", status=None)) == 2
        # the retry that succeeds replaces the failed row: still one row for that key
        store.put("g", {"x": 2}, {"y": 4})
        assert store.count("g") == 2 and store.rows("g", status="failed") == []


def test_export_csv_flattens_config_and_result(tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.put("g", {"method": "dqn", "seed": 0}, {"largest_n": 4, "curve": [1.0, 2.0]}, seconds=1.0)
        store.put("g", {"method": "ddqn", "seed": 1}, None, error="RuntimeError: x")
        out = store.export_csv(tmp_path / "out" / "all.csv")
    with out.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    by_method = {r["config.method"]: r for r in rows}
    assert by_method["dqn"]["result.largest_n"] == "4"
    assert json.loads(by_method["dqn"]["result.curve"]) == [1.0, 2.0]
    assert by_method["ddqn"]["status"] == "failed" and by_method["ddqn"]["error"] == "RuntimeError: x"


def test_store_refuses_unknown_status(tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(sqlite3.IntegrityError):
            with store.db:
                store.db.execute("INSERT INTO runs (key, kind, config, status, finished_at) VALUES ('k','g','{}','weird',0)")


# ---- a store is recognised by its schema; anything else is refused and left unchanged --------------------
import hashlib  # noqa: E402
import os  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from selflearn.core.errors import UserError  # noqa: E402
from selflearn.runs.store import SCHEMA_VERSION, check_store, inspect_store  # noqa: E402


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _foreign_db(path, wal=False):
    db = sqlite3.connect(path)
    if wal:
        db.execute("PRAGMA journal_mode=WAL")
    db.execute("CREATE TABLE users (id INTEGER PRIMARY KEY, name TEXT)")
    db.executemany("INSERT INTO users (name) VALUES (?)", [("ada",), ("alan",)])
    db.commit()
    db.close()
    return path


def _siblings(path):
    return sorted(p.name for p in path.parent.iterdir())


def test_a_new_store_names_its_format_and_version(tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.put("g", {"x": 1}, {"y": 1})
    db = sqlite3.connect(tmp_path / "r.sqlite")
    meta = dict(db.execute("SELECT name, value FROM selflearn_meta"))
    db.close()
    assert meta == {"format": "selflearn.results", "version": str(SCHEMA_VERSION)}
    assert inspect_store(tmp_path / "r.sqlite") == SCHEMA_VERSION
    assert inspect_store(tmp_path / "missing.sqlite") is None


@pytest.mark.parametrize("wal", [False, True])
def test_a_foreign_sqlite_database_is_refused_byte_identical(tmp_path, wal):
    path = _foreign_db(tmp_path / "theirs.db", wal=wal)
    before, files = _sha(path), _siblings(path)
    for readonly in (False, True):
        with pytest.raises(UserError, match="not a selflearn results store.*another program, with tables: users"):
            ResultsStore(path, readonly=readonly)
    with pytest.raises(UserError, match="another program"):
        check_store(path)
    assert _sha(path) == before and _siblings(path) == files  # not a byte changed, no journal left beside it
    db = sqlite3.connect(path)
    assert [r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")] == ["users"]
    db.close()


@pytest.mark.parametrize("content, why", [
    (b"name,score\nada,3\n", "not a SQLite database"),
    (b"\x00" * 5000, "not a SQLite database"),
    (b"SQLite format 3\x00" + b"\x01", "truncated"),
])
def test_a_file_that_is_not_a_store_is_refused_unchanged(tmp_path, content, why):
    path = tmp_path / "r.sqlite"
    path.write_bytes(content)
    with pytest.raises(UserError, match=why):
        ResultsStore(path)
    assert path.read_bytes() == content


def test_a_truncated_store_is_refused_unchanged(tmp_path):
    path = tmp_path / "r.sqlite"
    with ResultsStore(path) as store:
        for i in range(300):
            store.put("g", {"x": i}, {"curve": list(range(50))})
    whole = path.read_bytes()
    assert len(whole) > 8192
    cut = tmp_path / "cut.sqlite"
    cut.write_bytes(whole[: len(whole) // 2])
    for readonly in (False, True):
        with pytest.raises(UserError, match="truncated"):
            ResultsStore(cut, readonly=readonly)
    assert cut.read_bytes() == whole[: len(whole) // 2]


def test_a_damaged_store_is_refused(tmp_path):
    path = tmp_path / "r.sqlite"
    with ResultsStore(path) as store:
        for i in range(200):
            store.put("g", {"x": i}, {"curve": list(range(50))})
    data = bytearray(path.read_bytes())
    data[4096 * 2: 4096 * 2 + 64] = b"\xff" * 64  # garbage over a b-tree page's header, length unchanged
    path.write_bytes(bytes(data))
    with pytest.raises(UserError, match="not a selflearn results store"):
        ResultsStore(path)
    assert path.read_bytes() == bytes(data)


def test_a_newer_or_other_format_store_is_refused(tmp_path):
    path = tmp_path / "r.sqlite"
    ResultsStore(path).close()
    db = sqlite3.connect(path)
    db.execute("UPDATE selflearn_meta SET value = ? WHERE name = 'version'", (str(SCHEMA_VERSION + 1),))
    db.commit()
    db.close()
    with pytest.raises(UserError, match=f"schema version {SCHEMA_VERSION + 1}, newer"):
        ResultsStore(path)
    db = sqlite3.connect(path)
    db.execute("UPDATE selflearn_meta SET value = 'someone.else' WHERE name = 'format'")
    db.commit()
    db.close()
    with pytest.raises(UserError, match="names format 'someone.else'"):
        ResultsStore(path, readonly=True)


def test_a_first_version_store_is_recognised_and_upgraded_with_its_rows(tmp_path):
    path = tmp_path / "old.sqlite"
    db = sqlite3.connect(path)
    db.executescript("""
        CREATE TABLE runs (key TEXT PRIMARY KEY, kind TEXT NOT NULL, config TEXT NOT NULL,
            status TEXT NOT NULL CHECK (status IN ('ok', 'failed')), result TEXT, error TEXT, seconds REAL,
            finished_at REAL NOT NULL);
        CREATE INDEX runs_kind ON runs (kind);
    """)
    db.execute("INSERT INTO runs VALUES (?, 'g', '{\"x\": 1}', 'ok', '{\"y\": 1}', NULL, 0.5, 1.0)", (config_key({"x": 1}),))
    db.commit()
    db.close()
    assert inspect_store(path) == 1
    with ResultsStore(path, readonly=True) as store:  # read as it is
        assert [r["result"] for r in store.rows("g")] == [{"y": 1}] and store.leases() == []
    assert inspect_store(path) == 1
    with ResultsStore(path) as store:  # opened for writing: upgraded in place
        assert store.finished_keys("g") == {config_key({"x": 1})}
        store.put("g", {"x": 2}, {"y": 4})
    assert inspect_store(path) == SCHEMA_VERSION


def test_readonly_store_never_writes(tmp_path):
    path = tmp_path / "r.sqlite"
    with ResultsStore(path) as store:
        store.put("g", {"x": 1}, {"y": 1})
    before = _sha(path)
    with ResultsStore(path, readonly=True) as store:
        assert store.count("g") == 1
        with pytest.raises(UserError, match="read-only"):
            store.put("g", {"x": 2}, {"y": 4})
    assert _sha(path) == before
    with pytest.raises(UserError, match="does not exist"):
        ResultsStore(tmp_path / "nope.sqlite", readonly=True)
    assert not (tmp_path / "nope.sqlite").exists()


def test_unusable_store_paths_are_one_user_error_and_create_nothing(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(UserError, match="is a folder"):
        ResultsStore(tmp_path)
    with pytest.raises(UserError, match="is a file, not a folder"):
        ResultsStore(tmp_path / "afile" / "r.sqlite")
    with pytest.raises(UserError, match="not writable"):
        ResultsStore("/proc/selflearn-store.sqlite")
    with pytest.raises(UserError, match="does not exist"):
        check_store(tmp_path / "new.sqlite", must_exist=True)
    assert check_store(tmp_path / "sub" / "new.sqlite") == tmp_path / "sub" / "new.sqlite"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_an_empty_file_becomes_a_store(tmp_path):
    path = tmp_path / "r.sqlite"
    path.touch()  # e.g. made by a tool that opened the path first
    with pytest.raises(UserError, match="is empty"):
        ResultsStore(path, readonly=True)
    with ResultsStore(path) as store:
        store.put("g", {"x": 1}, {"y": 1})
    assert inspect_store(path) == SCHEMA_VERSION


class _FullDisk:
    """A connection whose writes fail as SQLite's do when the disk is full."""

    def __init__(self, db):
        self._db = db

    def execute(self, sql, *args):
        if sql.lstrip().upper().startswith(("INSERT", "UPDATE", "DELETE")):
            raise sqlite3.OperationalError("database or disk is full")
        return self._db.execute(sql, *args)

    def __getattr__(self, name):
        return getattr(self._db, name)

    def __enter__(self):
        return self._db.__enter__()

    def __exit__(self, *exc):
        return self._db.__exit__(*exc)


def test_a_full_disk_is_one_line_and_keeps_the_rows_before(tmp_path):
    path = tmp_path / "r.sqlite"
    with ResultsStore(path) as store:
        store.put("g", {"x": 1}, {"y": 1})
        store.db = _FullDisk(store.db)
        with pytest.raises(UserError, match="no space left on the device while writing results store") as err:
            store.put("g", {"x": 2}, {"y": 4})
        assert "\n" not in str(err.value)
        store.db = store.db._db
    with ResultsStore(path, readonly=True) as store:
        assert [r["config"]["x"] for r in store.rows("g")] == [1]


# ---- leases --------------------------------------------------------------------------------------------
def test_a_lease_keeps_a_job_from_a_second_driver_until_it_is_stored(tmp_path):
    path = tmp_path / "r.sqlite"
    a, b = ResultsStore(path), ResultsStore(path)  # two drivers (here: two connections of this process)
    key = config_key({"x": 1})
    assert a.try_lease("g", key).status == "leased"
    busy = b.try_lease("g", key)
    assert busy.status == "busy" and busy.holder.pid == os.getpid() and busy.holder.host == socket.gethostname()
    assert [row["owner"] for row in b.leases("g")] == [a.owner]
    a.put("g", {"x": 1}, {"y": 1})  # finishing drops the lease in the same transaction
    assert b.leases() == [] and b.try_lease("g", key).status == "finished"
    # a failed job is not finished: it may be leased again
    assert a.try_lease("g", config_key({"x": 2})).status == "leased"
    a.put("g", {"x": 2}, None, error="ValueError: no")
    assert b.try_lease("g", config_key({"x": 2})).status == "leased"
    b.release_leases()
    assert a.leases() == []
    a.close(), b.close()


def test_leases_of_dead_or_silent_owners_are_reclaimed(tmp_path):
    path = tmp_path / "r.sqlite"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    with ResultsStore(path) as store:
        now = time.time()
        with store.db:
            store.db.execute("INSERT INTO leases VALUES ('k-dead', 'g', 'x', ?, ?, ?, ?)",
                             (socket.gethostname(), dead_pid, now, now + 3600))  # owner gone, lease not yet expired
            store.db.execute("INSERT INTO leases VALUES ('k-old', 'g', 'y', 'elsewhere', 1, ?, ?)",
                             (now - 100, now - 1))  # another host, not renewed: expired
            store.db.execute("INSERT INTO leases VALUES ('k-live', 'g', 'z', 'elsewhere', 1, ?, ?)",
                             (now, now + 3600))  # another host, renewed: live
        got = {k: store.try_lease("g", k) for k in ("k-dead", "k-old", "k-live")}
        assert got["k-dead"].status == "leased" and got["k-dead"].reclaimed
        assert got["k-old"].status == "leased" and got["k-old"].reclaimed
        assert got["k-live"].status == "busy" and got["k-live"].holder.describe() == "pid 1 on elsewhere"
        assert {r["key"] for r in store.leases() if r["owner"] == store.owner} == {"k-dead", "k-old"}


def test_the_lease_keeper_renews_while_the_driver_lives(tmp_path):
    from selflearn.runs.store import LeaseKeeper

    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.try_lease("g", "k", ttl=0.4)
        first = store.leases()[0]["expires_at"]
        with LeaseKeeper(store, ttl=0.4):
            deadline = time.time() + 20
            while store.leases()[0]["expires_at"] == first and time.time() < deadline:
                time.sleep(0.05)
        assert store.leases()[0]["expires_at"] > first


def test_plan_says_which_store_it_used_and_how_many_episodes_it_reused(tmp_path):
    from clirun import run_cli

    store = tmp_path / "b.sqlite"
    argv = ["plan", "--episodes", "2", "--sims", "2", "--store", str(store), "--json"]
    code, out, err = run_cli(argv)
    assert code == 0, err
    assert f"results store {store}: 0 of 2 episode(s) reused from earlier runs, 2 run now" in err
    code, out2, err = run_cli(argv)
    assert code == 0, err
    assert f"results store {store}: 2 of 2 episode(s) reused from earlier runs, 0 run now" in err
    assert json.loads(out.splitlines()[-1])["points"] == json.loads(out2.splitlines()[-1])["points"]
