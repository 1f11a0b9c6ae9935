"""The README's main job: `selflearn demo` runs Part A's quick grid, a small PGP run and a short fetching
run, resumably.

The presets are shrunk here (monkeypatched) so the test runs the real code paths in seconds."""

from __future__ import annotations

import pytest

from tiny_demo import shrink


@pytest.mark.slow
def test_demo_runs_both_halves_and_resumes(tmp_path, monkeypatch, capsys):
    from selflearn.cli import main

    shrink(monkeypatch.setattr, monkeypatch.setitem)
    out = tmp_path / "demo"
    main(["demo", "--out", str(out), "--workers", "1"])
    index = (out / "README.md").read_text()
    assert "partA/report.md" in index and "pgp/report.md" in index and "fetch/report.md" in index
    fetch = (out / "fetch" / "report.md").read_text()
    assert "| pomcpow | 2 | 1 |" in fetch and (out / "fetch" / "episode.png").stat().st_size > 0
    part_a = (out / "partA" / "report.md").read_text()
    assert part_a.startswith("# Part A, quick grid") and "lookup" in part_a.lower()
    part_b = (out / "pgp" / "report.md").read_text()
    assert "| pgp | 3 |" in part_b and "| pomcpow | 3 |" in part_b
    with partA_store(out) as store:
        n_cells = store.count()
    main(["demo", "--out", str(out), "--workers", "1", "--no-part-b", "--no-fetch"])  # rerun: nothing recomputed
    with partA_store(out) as store:
        assert store.count() == n_cells


def partA_store(out):
    from selflearn.runs.store import ResultsStore

    return ResultsStore(out / "partA" / "partA.sqlite")


def test_demo_with_nothing_to_run_is_one_line(capsys):
    from selflearn.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["demo", "--no-part-a", "--no-part-b", "--no-fetch"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nothing to run" in err
