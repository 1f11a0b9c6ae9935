"""Part A grid: presets enumerate every valid combination, cells are unique and ordered, protocols run."""

import itertools

import pytest

from selflearn.core.errors import UserError
from selflearn.partA import cells, presets
from selflearn.partA import grid as partA
from selflearn.partA.lookup import action_space, state_space
from selflearn.runs.store import config_key


def combos(cells, protocol):
    return {(c["method"], c["memory"], c["base"], c["exploration"]) for c in cells if c["protocol"] == protocol}


def test_paper_grid_is_every_valid_combination():
    cells = presets.grid_configs("paper", seeds=1)
    bit = [c for c in cells if c["protocol"] == "bitflip"]
    pend = [c for c in cells if c["protocol"] == "pendulum"]
    ou = [c for c in cells if c["protocol"] == "ou-study"]
    # methods with their valid explorations: dqn/ddqn take eg; ddpg takes egc, ou, oua
    method_explore = {("dqn", "eg"), ("ddqn", "eg"), ("ddpg", "egc"), ("ddpg", "ou"), ("ddpg", "oua")}
    memories = {("expr", None), ("prank", None), ("pprop", None)} | {(h, b) for h in ("her", "hergd") for b in ("expr", "prank", "pprop")}
    assert combos(bit, "bitflip") == {(m, mem, b, e) for (m, e), (mem, b) in itertools.product(method_explore, memories)}
    # no goal-conditioned pendulum: HER is refused there by the run builder; HERGD discovers its goal
    pend_memories = memories - {("her", b) for b in ("expr", "prank", "pprop")}
    assert combos(pend, "pendulum") == {(m, mem, b, e) for (m, e), (mem, b) in itertools.product(method_explore, pend_memories)}
    assert len(bit) == 5 * 9 * 2 * 4 and len(pend) == 5 * 6 * 2 * 4 and len(ou) == 4
    assert {c["batch_size"] for c in bit} == {16, 32, 64, 128} and {c["reward"] for c in bit} == {"shaped", "non-shaped"}
    # the paper's protocols
    assert {(c["attempts"], c["episodes"], c["flips"]) for c in bit} == {(5, 50, 200)}
    assert {(c["episodes"], c["steps"], c["test_every"], c["test_episodes"]) for c in pend} == {(250, 300, 10, 20)}
    keys = [config_key(c) for c in cells]
    assert len(set(keys)) == len(keys)


def test_seeds_multiply_and_order_fills_the_table_first():
    one, three = presets.grid_configs("paper", 1), presets.grid_configs("paper", 3)
    train = lambda cells: [c for c in cells if c["protocol"] != "ou-study"]  # noqa: E731
    assert len(train(three)) == 3 * len(train(one))
    assert [c["seed"] for c in train(three)][: len(train(one))] == [0] * len(train(one))
    # within a seed, batch 64 comes first, then 32, then 128, then 16
    batches = [c["batch_size"] for c in train(one)]
    firsts = [batches.index(b) for b in (64, 32, 128, 16)]
    assert firsts == sorted(firsts)
    # and the first 12 cells already measure every method in each of the 8 cells of the lookup table
    first = train(one)[:12]
    assert len({(action_space(c["method"]), state_space(c["protocol"]), c["reward"]) for c in first}) == 8
    assert len({(c["protocol"], c["reward"], c["method"]) for c in first}) == 12
    with pytest.raises(UserError, match="--seeds"):
        presets.grid_configs("quick", seeds=0)


def test_quick_grid_covers_every_lookup_table_cell():
    cells = presets.grid_configs("quick")
    covered = {(action_space(c["method"]), state_space(c["protocol"]), c["reward"]) for c in cells if c["protocol"] != "ou-study"}
    assert covered == {(a, s, r) for a in ("continuous", "discrete") for s in ("continuous", "discrete")
                       for r in ("non-shaped", "shaped")}
    # the paper's picks are in the quick grid, so agreement can be measured
    memories = {(c["method"], c["memory"], c["base"]) for c in cells if c["protocol"] == "bitflip"}
    assert {("ddqn", "hergd", "pprop"), ("ddpg", "hergd", "pprop"), ("ddqn", "pprop", None), ("ddpg", "expr", None)} <= memories
    assert len(cells) < len(presets.grid_configs("paper"))
    assert len({c["batch_size"] for c in cells if c["protocol"] == "bitflip"}) >= 2  # some batch-size study


def test_run_config_of_a_cell():
    c = next(c for c in presets.grid_configs("paper") if c["protocol"] == "bitflip" and c["memory"] == "hergd"
             and c["method"] == "ddpg" and c["exploration"] == "oua")
    rc = cells.run_config(c, n_bits=5)
    assert (rc.env, rc.method, rc.memory, rc.memory_base, rc.explore, rc.n_bits) == ("bitflip", "ddpg", "hergd", c["base"], "oua", 5)
    assert rc.batch_size == c["batch_size"] and rc.max_episode_steps == 200 and rc.episodes == 50
    assert rc.oua_decay_steps == 50 * 200  # exploration ends with the training budget (paper 5.2)


def test_cell_dispatch_and_unknown_protocol():
    ou = next(c for c in presets.grid_configs("quick") if c["protocol"] == "ou-study")
    result = cells.cell({**ou, "steps": 100})
    assert len(result["trace"]) == 100
    with pytest.raises(UserError, match="unknown protocol"):
        cells.cell({"protocol": "chess"})
    with pytest.raises(UserError, match="unknown grid"):
        partA.evaluate("huge")


TINY = presets.Preset(
    name="tiny", methods=("ddqn", "ddpg"), memories=(("expr", None), ("hergd", "pprop")), batch_sizes=(8,),
    explorations=("eg", "ou"), rewards=("shaped",), pendulum_memories=(("expr", None),),
    attempts=2, episodes=2, flips=4, max_n=2, pendulum_episodes=2, pendulum_steps=10, test_every=1, test_episodes=2,
    ou_steps=50, run=dict(learning_starts=4, hidden=(8,)))


def test_pendulum_protocol_test_schedule():
    from selflearn.partA.protocols import pendulum_protocol

    c = presets.cell_config(TINY, presets.Combo("pendulum", "ddqn", "expr", None, "eg", ("shaped",), (8,)), "shaped", 8, 0)
    rc = cells.run_config(c)
    out = pendulum_protocol(rc, episodes=7, test_every=3, test_episodes=2, steps=10)
    assert out["eval_episodes"] == [3, 6] and out["episodes"] == 7 and out["env_steps"] == 70
    assert len(out["eval_mean"]) == len(out["eval_std"]) == 2 and all(s >= 0 for s in out["eval_std"])
    assert all(-16.3 * 10 <= m <= 0 for m in out["eval_mean"])  # shaped reward in [-16.27, 0] per step
    again = pendulum_protocol(rc, episodes=7, test_every=3, test_episodes=2, steps=10)
    assert again["eval_mean"] == out["eval_mean"]  # same config and seed, same numbers
    with pytest.raises(UserError):
        pendulum_protocol(rc, episodes=7, test_every=0)


def test_evaluate_and_report_cli_on_a_tiny_grid(tmp_path, monkeypatch, capsys):
    from selflearn.cli import main

    monkeypatch.setitem(presets.PRESETS, "quick", TINY)
    store, out = tmp_path / "r.sqlite", tmp_path / "report"
    main(["evaluate", "--grid", "quick", "--workers", "1", "--store", str(store)])
    first = capsys.readouterr().out
    n = len(presets.grid_configs(TINY))
    assert f"{n} cells, 0 already finished, {n} run, 0 failed" in first
    main(["evaluate", "--grid", "quick", "--workers", "1", "--store", str(store), "--report", str(out)])
    assert f"{n} cells, {n} already finished, 0 run" in capsys.readouterr().out  # nothing recomputed
    text = (out / "report.md").read_text()
    assert "## The lookup table" in text and "not measured" in text  # the tiny grid has no non-shaped cells
    assert (out / "results.csv").is_file() and (out / "lookup.csv").is_file()
    from selflearn.runs.store import ResultsStore

    with ResultsStore(store) as s:
        rows = s.rows(presets.KIND)
    assert len(rows) == n
    bit = [r["result"] for r in rows if r["config"]["protocol"] == "bitflip"]
    assert bit and all(0 <= r["largest_n"] <= 2 and 0 <= r["success_rate"] <= 1 for r in bit)


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    from selflearn.cli import main

    for argv, needle in ((["evaluate", "--grid", "huge"], "unknown grid 'huge'"),
                         (["report", "--store", str(tmp_path / "none.sqlite"), "--out", str(tmp_path)], "does not exist")):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1


def test_run_quick_grid_and_report_is_the_main_job(tmp_path, monkeypatch):
    tiny = presets.Preset(name="tiny", methods=("dqn",), memories=(("expr", None),), batch_sizes=(8,), explorations=("eg",),
                          rewards=("shaped",), attempts=1, episodes=2, flips=4, max_n=2, pendulum_episodes=2,
                          pendulum_steps=5, test_every=1, test_episodes=1, ou_steps=20,
                          run=dict(learning_starts=4, hidden=(8,)))
    monkeypatch.setitem(presets.PRESETS, "quick", tiny)
    md = partA.run_quick_grid_and_report(tmp_path / "demo", workers=1, show_progress=False)
    assert md == tmp_path / "demo" / "report.md"
    text = md.read_text()
    assert text.startswith("# Part A, quick grid") and "--grid quick --workers 1" in text
    assert f"{len(presets.grid_configs(tiny))} finished cells" in text
    assert (tmp_path / "demo" / "partA.sqlite").is_file() and (tmp_path / "demo" / "ou_oua_traces.png").is_file()


def test_bitflip_cell_runs_the_curriculum_and_stops_at_the_first_failing_n(monkeypatch):
    import selflearn.rl.trainer as trainer

    seen = []

    def fake_train(config, callback=None, **_):
        # attempt 0 of n <= 3 passes its greedy test after episode 2; everything else fails for 25 episodes
        seen.append((config.n_bits, config.seed, config.max_episode_steps, config.batch_size, config.memory_base))
        solves = config.n_bits <= 3 and len([s for s in seen if s[0] == config.n_bits]) == 1
        episodes = 0
        for episode in range(config.episodes):
            episodes += 1
            ok = solves and episode == 1
            if callback({"episode": episode, "eval": {"success_rate": 1.0 if ok else 0.0}}):
                break
        return {"seconds": 0.5, "env_steps": episodes * config.max_episode_steps}

    monkeypatch.setattr(trainer, "train", fake_train)
    c = next(c for c in presets.grid_configs("quick") if c["protocol"] == "bitflip" and c["memory"] == "hergd")
    out = cells.cell(c)
    assert out["largest_n"] == 3 and out["attempts"] == 4 * c["attempts"] and out["successes"] == 3
    assert [p["n"] for p in out["per_n"]] == [1, 2, 3, 4]  # n = 4 failed every attempt: the curriculum stopped
    assert out["per_n"][0]["episodes_to_solve"] == [2] + [None] * (c["attempts"] - 1)
    assert out["env_steps"] == (3 * (2 + (c["attempts"] - 1) * c["episodes"]) + c["attempts"] * c["episodes"]) * c["flips"]
    assert out["train_seconds"] == 0.5 * 4 * c["attempts"]
    assert len({s[1] for s in seen}) == len(seen), "a fresh seed per attempt"
    assert {(s[2], s[3], s[4]) for s in seen} == {(c["flips"], c["batch_size"], c["base"])}
