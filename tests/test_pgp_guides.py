"""Learned guides in POMCPOW (PGP slides 13-22), the CLI, and a tiny end-to-end pipeline run."""

import json

import numpy as np
import pytest
import torch

from selflearn.partB.evaluator import get_domain  # the layer that discovers the domains
from selflearn.plan.episode import run_episode
from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams

torch.set_num_threads(1)
TINY_NET = dict(d_model=16, n_layers=1, n_heads=1, d_ff=32, head_hidden=16, vae_hidden=16, latent_dim=4)
TINY_TRAIN = dict(steps=12, eval_every=6, batch_pairs=32, value_batch=32, policy_batch=32, vae_histories=8,
                  vae_actions=8, heldout_pairs=64, net=TINY_NET)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    from selflearn.partB.pipeline import collect, train

    root = tmp_path_factory.mktemp("pgp")
    ds = collect(root / "data.npz", episodes=3, sims=10, seed=500, workers=1, progress=False)
    for m in ("pgp", "sf-pgp", "igp"):
        train(ds, m, root / "models" / m, TINY_TRAIN, progress=False)
    return root


@pytest.mark.parametrize("method", ["pgp", "sf-pgp", "igp"])
def test_each_learned_guide_plugs_into_pomcpow_and_plans(models, method):
    from selflearn.pgp.guides import make_guide

    guide = make_guide(method, models / "models")
    ep = run_episode(get_domain("lightdark"), seed=3, params=POMCPOWParams(sims=12), guide=guide)
    assert ep.steps >= 1 and len(ep.sims) == ep.steps and all(n == 12 for n in ep.sims)
    assert np.all(np.hypot(ep.actions[:, 0], ep.actions[:, 1]) <= 2.0 + 1e-9)  # VAE actions clipped to the domain
    c = guide.calls
    assert c["value"] > 0 and c["decode"] > 0 and c["rollout"] == 0  # learned V instead of rollouts, VAE proposals
    # same seed, same episode
    again = run_episode(get_domain("lightdark"), seed=3, params=POMCPOWParams(sims=12), guide=make_guide(method, models / "models"))
    np.testing.assert_array_equal(ep.actions, again.actions)


def test_tree_encodings_are_incremental_and_equal_full_history_encoding(models):
    from selflearn.pgp.guides import make_guide

    guide = make_guide("pgp", models / "models")
    domain = get_domain("lightdark")
    ep = run_episode(domain, seed=1, params=POMCPOWParams(sims=5), guide=guide)  # a few executed steps first
    from selflearn.plan.belief import BootstrapFilter
    from selflearn.plan.model import ExecutedHistory

    rng = np.random.default_rng(0)
    model, s = domain.sample_problem(rng)
    executed = ExecutedHistory(goal=model.goal, action_dim=2, obs_dim=2, observations=[ep.observations[0]])
    for a, o in zip(ep.actions[:2], ep.observations[1:3]):
        executed.actions.append(a), executed.observations.append(o), executed.rewards.append(-1.0)
    belief = BootstrapFilter(model, 50).initial(executed.observations[0], rng)
    before = guide.calls["encode"]
    res = POMCPOW(POMCPOWParams(sims=40), guide).plan(model, belief, executed, rng, keep_tree=True)
    nodes, stack = [], [res.tree.root]
    while stack:
        h = stack.pop()
        nodes.append(h)
        for ha in h.children:
            stack.extend(ha.children)
    encoded = [h for h in nodes if "enc" in h.cache]
    assert len(encoded) > 10
    # one new encoding per encoded node (each child adds one step to its parent's cache)
    assert guide.calls["encode"] - before == len(encoded)
    for h in encoded:
        acts, obs = h.history()
        full = guide.fast.encode(model.goal, acts, obs)[0]
        np.testing.assert_allclose(h.cache["enc"][0], full, atol=2e-5)
        assert h.cache["enc"][1][0].shape[0] == len(obs) + 1  # goal + o_0 + one token per action


def test_every_fourth_new_action_is_uniform(models):
    from selflearn.pgp.guides import make_guide
    from selflearn.plan.model import ExecutedHistory
    from selflearn.plan.pomcpow import SearchTree

    guide = make_guide("pgp", models / "models")
    model, s = get_domain("lightdark").sample_problem(np.random.default_rng(0))
    tree = SearchTree(model, ExecutedHistory(goal=model.goal, action_dim=2, obs_dim=2, observations=[s]), 30, False)
    guide.begin_step(tree)
    rng = np.random.default_rng(0)
    for _ in range(12):
        guide.propose_action(tree.root, rng)
    assert guide.calls["uniform"] == 3 and guide.calls["decode"] == 2  # 9 VAE actions from batches of 8


def test_plan_cli_runs_a_learned_planner(models, tmp_path, capsys):
    from selflearn.cli import main

    main(["plan", "--planner", "sf-pgp", "--model", str(models / "models"), "--sims", "4", "--episodes", "2", "--json",
          "--store", str(tmp_path / "s.sqlite")])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    out = json.loads(last)
    assert out["episodes"] == 2 and 0.0 <= out["success_rate"] <= 1.0 and out["sims_per_second"] > 0


def test_value_is_monotone_in_the_preference_score(models, monkeypatch):
    """The calibration keeps the learned ranking: a higher V gives a higher node value, through the guide's
    own ``value`` (the learned V is stubbed to return the node's score, the calibration is the checkpoint's)."""
    from types import SimpleNamespace

    from selflearn.pgp.guides import make_guide

    guide = make_guide("pgp", models / "models")
    assert guide.a > 0
    monkeypatch.setattr(guide.fast, "value", lambda encoding: encoding)     # V(h) = the node's score
    rng = np.random.default_rng(0)
    scores = (-3.0, 0.0, 3.0)
    vals = [guide.value(SimpleNamespace(cache={"enc": (v, None)}), np.zeros(2), rng) for v in scores]
    assert guide.calls["value"] == 3 and guide.calls["rollout"] == 0
    assert vals[0] < vals[1] < vals[2] <= guide.value_scale
    np.testing.assert_allclose(vals, [guide.value_scale / (1 + np.exp(-(guide.a * v + guide.b))) for v in scores])


@pytest.mark.slow
def test_cli_collect_train_and_tiny_pipeline_report(tmp_path, capsys):
    from selflearn.cli import main
    from selflearn.partB.pipeline import PipelineConfig, run_pipeline

    data = tmp_path / "h.npz"
    main(["pgp", "collect", "--episodes", "2", "--sims", "6", "--out", str(data)])
    assert "wrote" in capsys.readouterr().out and data.exists()
    main(["pgp", "train", "--data", str(data), "--method", "igp", "--steps", "4", "--out", str(tmp_path / "m")])
    assert (tmp_path / "m" / "model.safetensors").exists() and (tmp_path / "m" / "training_curve.png").exists()
    # light-dark trains without the policy phase unless asked; --policy-phase adds it
    from selflearn.pgp.checkpoint import load_checkpoint
    assert "policy_best_step" not in load_checkpoint(tmp_path / "m").extra
    main(["pgp", "train", "--data", str(data), "--method", "igp", "--steps", "4", "--policy-phase", "--out",
          str(tmp_path / "m2")])
    extra = load_checkpoint(tmp_path / "m2").extra
    assert extra["policy_steps_run"] > 0 and 0 <= extra["policy_best_step"] <= extra["policy_steps_run"]
    cfg = PipelineConfig(out=str(tmp_path / "run"), episodes=3, collect_sims=8, data_sizes=(2, 3), eval_sims=(3,),
                         eval_episodes=2, study_sims=(3,), trajectory_sims=3, train=TINY_TRAIN, workers=1, progress=False)
    result = run_pipeline(cfg, log=lambda *_: None, command="test")
    report = (tmp_path / "run" / "report.md").read_text()
    for part in ("## Success rate and steps", "| pgp | 3 |", "| igp | 3 |", "| pomcpow | 3 |", "## Checks", "Data-size study",
                 "sweep.png", "trajectory_pgp_seed0.png"):
        assert part in report, part
    assert (tmp_path / "run" / "sweep.png").exists() and (tmp_path / "run" / "data_size.png").exists()
    assert {c["claim"].split(":")[0] for c in result["claims"]} >= {"target", "slides"}
    # rerun: everything is reused / skipped, same numbers
    again = run_pipeline(cfg, log=lambda *_: None, command="test")
    assert json.dumps(again["rows"]) == json.dumps(result["rows"])  # NaN-safe comparison
    # the rerun reports the phase times of the run that did the work, not the seconds of reuse
    assert again["timings"]["train"] == pytest.approx(result["timings"]["train"])
    assert again["timings"]["collect"] == pytest.approx(result["timings"]["collect"])
    stop = {k: (v["steps_cap"], v["steps_run"]) for k, v in again["train"].items()}
    assert stop and all(cap == TINY_TRAIN["steps"] and 0 < run <= cap for cap, run in stop.values())
    assert "| step cap | steps run | early stopping fired |" in (tmp_path / "run" / "report.md").read_text()


def test_root_encoding_is_carried_from_step_to_step(models):
    """begin_step adds the executed step to the previous root's encoding: equal to a full encoding."""
    from selflearn.pgp.guides import make_guide

    guide = make_guide("igp", models / "models")
    ep = run_episode(get_domain("lightdark"), seed=2, params=POMCPOWParams(sims=3), guide=guide)
    goal, acts, obs, state = guide._executed
    assert len(acts) == ep.steps - 1  # the last search ran before the last executed step
    full = guide.fast.encode(goal, acts, obs)[0]
    np.testing.assert_allclose(state[0], full, atol=2e-5)
    assert state[1][0].shape[0] == len(obs) + 1


def test_plan_model_retrained_into_the_same_folder_gets_fresh_results(models, tmp_path, capsys):
    """Stored episodes are keyed by the hash of the checkpoint files: a retrained model is re-evaluated."""
    import shutil

    from selflearn.cli import main
    from selflearn.partB import evaluator as P
    from selflearn.partB.pipeline import train
    from selflearn.runs.store import ResultsStore
    from selflearn.plan.history import HistoryBatch

    folder = tmp_path / "igp"
    shutil.copytree(models / "models" / "igp", folder)
    args = ["plan", "--planner", "igp", "--model", str(folder), "--sims", "4", "--episodes", "2", "--json",
            "--store", str(tmp_path / "s.sqlite")]
    main(args)
    main(args)  # unchanged model: every episode is reused
    with ResultsStore(tmp_path / "s.sqlite") as store:
        first = {r["config"]["model"] for r in store.rows(P.KIND)}
        assert store.count(P.KIND) == 2 and len(first) == 1
    train(HistoryBatch.load(models / "data.npz"), "igp", folder, dict(TINY_TRAIN, seed=1), progress=False)
    main(args)
    capsys.readouterr()
    with ResultsStore(tmp_path / "s.sqlite") as store:
        keys = {r["config"]["model"] for r in store.rows(P.KIND)}
        assert store.count(P.KIND) == 4 and len(keys) == 2 and first < keys  # fresh episodes for the new model


def test_a_store_keyed_by_the_model_files_hash_is_resumed_not_computed_again(models, tmp_path, monkeypatch, capsys):
    """Stores written before the learned guides keyed their episodes by ``model_identity`` hold them under the
    hash of the checkpoint files: ``plan`` adopts those episodes under the new key instead of rerunning them,
    and adopts nothing of another model."""
    import json
    import shutil

    from selflearn.cli import main
    from selflearn.partB import evaluator as P
    from selflearn.runs.store import ResultsStore
    from selflearn.plan.registry import PLANNERS

    folder = tmp_path / "igp"
    shutil.copytree(models / "models" / "igp", folder)
    args = ["plan", "--planner", "igp", "--model", str(folder), "--sims", "4", "--episodes", "3", "--json"]
    main(args + ["--store", str(tmp_path / "new.sqlite")])
    fresh = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    entry = PLANNERS.get("igp")
    earlier = P.files_hash(entry, str(folder))
    assert earlier != P.model_hash(entry, str(folder))
    with ResultsStore(tmp_path / "new.sqlite") as new, ResultsStore(tmp_path / "old.sqlite") as old:
        rows = new.rows(P.KIND)
        for r in rows[:2]:   # the store as the earlier code wrote it, two of the three episodes
            old.put(P.KIND, dict(r["config"], model=earlier), r["result"], seconds=r["seconds"])
        other = rows[2]      # the third under another model's hash: not this model's episode
        old.put(P.KIND, dict(other["config"], model="0" * 16), dict(other["result"], success=True), seconds=1.0)
    ran = []
    real = P.plan_episode_job
    monkeypatch.setattr(P, "plan_episode_job", lambda c: ran.append(c["seed"]) or real(c))
    main(args + ["--store", str(tmp_path / "old.sqlite")])
    resumed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert ran == [other["config"]["seed"]]          # only the episode the old store did not have ran
    clock = ("plan_seconds", "sims_per_second", "store", "ran", "skipped")

    def strip(x):  # every figure but the wall-clock ones and the run's own counts
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if not k.startswith(clock)}
        return [strip(v) for v in x] if isinstance(x, list) else x

    assert strip(resumed) == strip(fresh) and strip(fresh)["points"][0]["episodes"] == 3
    with ResultsStore(tmp_path / "old.sqlite") as old:
        assert old.count(P.KIND) == 3 + 3            # the earlier rows stay; the three under the new key
