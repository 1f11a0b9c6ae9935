"""The planning evaluator and ``selflearn plan``: store, resume, summaries, plots, bad input, collection."""

import json
import subprocess
import sys

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.partB import evaluator as P
from selflearn.runs.executor import LocalExecutor
from selflearn.runs.store import ResultsStore
from selflearn.plan.episode import EpisodeResult
from selflearn.plan.history import ARRAYS, HistoryBatch


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-c", "from selflearn.cli import main; main()", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def test_cli_json_plot_and_resume(tmp_path):
    store = tmp_path / "b.sqlite"
    args = ["plan", "--domain", "lightdark", "--planner", "pomcpow", "--sims", "5,20", "--episodes", "3",
            "--seed", "11", "--workers", "1", "--json", "--plot", str(tmp_path / "plots"), "--store", str(store)]
    out = run_cli(*args)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    for k in ("success_rate", "mean_steps", "mean_return", "sims_per_second", "episodes"):
        assert k in res
    assert res["episodes"] == 3 and res["sims"] == 20 and len(res["points"]) == 2
    assert res["sims_per_second"] > 0
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "plan_lightdark_pomcpow.png", "trajectory_lightdark_pomcpow_20sims_seed11.png"]
    with ResultsStore(store) as st:
        rows = st.rows(P.KIND)
        assert len(rows) == 6 and {r["config"]["seed"] for r in rows} == {11, 12, 13}
    again = run_cli(*args[:-4], "--store", str(store))        # same episodes: all skipped, same numbers
    assert again.returncode == 0
    assert json.loads(again.stdout.strip().splitlines()[-1])["points"] == res["points"]
    with ResultsStore(store) as st:
        assert st.count(P.KIND) == 6


@pytest.mark.parametrize("args,needle", [
    (["--domain", "nope"], "unknown domain 'nope'"),
    (["--planner", "nope"], "unknown planner 'nope'"),
    (["--sims", "0"], "--sims must be positive"),
    (["--sims", "ten"], "--sims 'ten'"),
    (["--param", "c"], "malformed parameter 'c'"),
    (["--param", "c=abc"], "c='abc'"),
    (["--param", "foo=1"], "unknown POMCPOW parameter 'foo'"),
    (["--episodes", "0"], "--episodes must be a whole number >= 1"),
    (["--world", "mujoco"], "--world mujoco: domain 'lightdark' executes its episodes in analytic only"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle, tmp_path, capsys):
    from selflearn.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["plan", *args, "--store", str(tmp_path / "x.sqlite")])
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines


def test_learned_planner_needs_a_model():
    for name in ("pgp", "sf-pgp", "igp"):
        assert P.PLANNERS.get(name).info["needs_model"] is True
    with pytest.raises(UserError, match="needs --model"):
        P.check_planner("pgp", None)
    with pytest.raises(UserError, match="does not exist"):
        P.check_planner("igp", "/nonexistent/dir")


def test_registries_list_the_built_in_components():
    assert {"lightdark"} <= set(P.DOMAINS.names())
    assert set(P.PLANNERS.names()) >= {"pomcpow", "igp", "sf-pgp", "pgp"}
    assert P.PLANNERS.get("pomcpow").info.get("needs_model", False) is False


def test_summary_statistics_by_hand():
    results = [
        {"success": True, "steps": 10, "return": 91.0, "plan_seconds_per_step": 0.1, "sims_per_second": 1000, "sims_total": 1000},
        {"success": True, "steps": 20, "return": 81.0, "plan_seconds_per_step": 0.1, "sims_per_second": 1000, "sims_total": 2000},
        {"success": False, "steps": 30, "return": -30.0, "plan_seconds_per_step": 0.2, "sims_per_second": 500, "sims_total": 3000},
        {"success": False, "steps": 30, "return": -30.0, "plan_seconds_per_step": 0.2, "sims_per_second": 500, "sims_total": 3000},
    ]
    s = P.summarise_results(results)
    assert s["success_rate"] == 0.5 and s["success_se"] == pytest.approx(0.25)     # sqrt(.5 * .5 / 4)
    assert s["mean_steps"] == 15.0 and s["steps_se"] == pytest.approx(5.0)          # successes only
    assert s["mean_return"] == pytest.approx(28.0)
    assert s["sims_per_second"] == pytest.approx(9000 / (1 + 2 + 6 + 6))


def test_paired_seeds_and_keys():
    cfg = P.plan_configs("lightdark", "pomcpow", [10, 100], 4, seed=5)
    assert len(cfg) == 8
    assert [c["seed"] for c in cfg if c["params"]["sims"] == 10] == [c["seed"] for c in cfg if c["params"]["sims"] == 100] == [5, 6, 7, 8]


def test_evaluate_through_the_executor_matches_a_direct_episode(tmp_path):
    cfg = P.plan_configs("lightdark", "pomcpow", [15], 2, seed=3)
    with ResultsStore(tmp_path / "s.sqlite") as st:
        summary = P.evaluate(st, cfg, LocalExecutor(2), show_progress=False)
        assert summary.ran == 2 and summary.failed == 0
        stored = {r["config"]["seed"]: r["result"] for r in st.rows(P.KIND)}
    direct = P.plan_episode_job(cfg[0])
    assert stored[3]["success"] == direct["success"] and stored[3]["path"] == direct["path"]


def test_collect_job_returns_the_learning_data():
    out = P.collect_job({"domain": "lightdark", "seed": 4, "params": {"sims": 20}})
    h = out["histories"]
    steps = out["metrics"]["steps"]
    exe, sim = h.select(h.executed), h.select(~h.executed)
    assert h.executed[0] and len(exe) == 1 and exe.lengths[0] == steps and exe.prefix[0] == steps
    assert len(sim) == 20 * steps and np.all(sim.episode == 4) and np.array_equal(sim.goal[0], exe.goal[0])
    assert set(np.unique(sim.prefix)) == set(range(steps))
    # every simulated history starts with its step's executed prefix
    for i in range(0, len(sim), 17):
        t = sim.prefix[i]
        np.testing.assert_array_equal(sim.actions[i, :t], exe.actions[0, :t])
        np.testing.assert_array_equal(sim.observations[i, : t + 1], exe.observations[0, : t + 1])


def test_keep_failures_subsamples_failure_histories_only():
    full = P.collect_job({"domain": "lightdark", "seed": 4, "params": {"sims": 20}})["histories"]
    part = P.collect_job({"domain": "lightdark", "seed": 4, "params": {"sims": 20}, "keep_failures": 0.2})["histories"]
    assert part.success.sum() == full.success.sum() and part.n_episodes == 1
    assert 0 < (~part.success).sum() < 0.5 * (~full.success).sum()
    with pytest.raises(UserError, match="keep-failures"):
        P.collect_job({"domain": "lightdark", "seed": 4, "keep_failures": 0.0})


def test_history_batch_save_load_roundtrip(tmp_path):
    h = P.collect_job({"domain": "lightdark", "seed": 1, "params": {"sims": 10}})["histories"]
    h.meta = {"domain": "lightdark", "sims": 10}
    path = h.save(tmp_path / "h.npz")
    back = HistoryBatch.load(path)
    assert back.meta == {"domain": "lightdark", "sims": 10}
    assert all(np.array_equal(getattr(h, k), getattr(back, k)) for k in ARRAYS)
    both = HistoryBatch.concat([h, back])
    assert len(both) == 2 * len(h) and both.n_episodes == 2
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(UserError, match="not a selflearn history file"):
        HistoryBatch.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", meta=np.asarray('{"format": "something else"}'),
             **{k: getattr(h, k) for k in ARRAYS})
    with pytest.raises(UserError, match="history format"):
        HistoryBatch.load(tmp_path / "other.npz")
    with pytest.raises(UserError, match="disagree in shape"):
        HistoryBatch(**{k: getattr(h, k) for k in ARRAYS[:-1]}, episode=np.zeros(3))


def test_plots_are_written(tmp_path):
    cfg = P.plan_configs("lightdark", "pomcpow", [10], 1, seed=0)[0]
    ep = P.trajectory_episode(cfg)
    assert ep.beliefs is not None and len(ep.beliefs) >= 1
    p = P.plot_trajectory(ep, tmp_path / "t.png")
    toy = P.plot_trajectory(ep, tmp_path / "plain.png", domain="test_plan_extension:ToyDomain")  # no own drawing
    assert toy.stat().st_size > 10_000
    rows = [{"planner": "pomcpow", "sims": s, "success_rate": r, "success_se": 0.05, "mean_steps": 20, "steps_se": 1}
            for s, r in [(1, 0.0), (10, 0.1), (100, 0.4)]]
    q = P.plot_sweep(rows, tmp_path / "s.png")
    assert p.stat().st_size > 10_000 and q.stat().st_size > 10_000


def test_a_stored_light_dark_episode_is_drawn_from_its_row_without_planning_it_again(tmp_path, monkeypatch):
    """The row holds the path and the beliefs the picture shows; a row without them (an older store) and a
    missing row plan the episode again, with the same seed."""
    cfg = P.plan_configs("lightdark", "pomcpow", [8], 1, seed=4)[0]
    with ResultsStore(tmp_path / "s.sqlite") as st:
        P.evaluate(st, [cfg], LocalExecutor(1), show_progress=False)
        stored = P.stored_results(st, [cfg])
    rerun = P.trajectory_episode(cfg)
    real = P._episode_from_config
    monkeypatch.setattr(P, "_episode_from_config", lambda *a, **k: pytest.fail("planned again"))
    ep = P.trajectory_episode(cfg, stored)
    assert isinstance(ep, P.StoredEpisode) and (ep.seed, ep.steps, ep.success) == (4, rerun.steps, rerun.success)
    assert np.allclose(ep.states, rerun.states, atol=1e-4) and len(ep.beliefs) <= 4
    assert P.plot_trajectory(ep, tmp_path / "t.png").stat().st_size > 10_000
    planned = []
    monkeypatch.setattr(P, "_episode_from_config", lambda *a, **k: planned.append(k) or real(*a, **k))
    old = {key: {k: v for k, v in row.items() if k != "beliefs"} for key, row in stored.items()}
    for rows in (old, {}, None):
        assert isinstance(P.trajectory_episode(cfg, rows), EpisodeResult)
    assert planned == [{"keep_beliefs": True}] * 3
