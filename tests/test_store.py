"""Results store: keys are stable config hashes, one row per key, failed rows kept with their error, CSV export."""

import csv
import json
import sqlite3

import numpy as np
import pytest

from selflearn.experiments.store import ResultsStore, config_key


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
