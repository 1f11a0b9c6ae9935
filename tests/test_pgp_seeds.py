"""The PGP pipeline with several training seeds, choices on validation seeds, and its report regenerated
from the run's files (issue 28 items 6 and 7), on a tiny light-dark run of two training seeds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.partB import evaluator as planning
from selflearn.partB import pipeline
from selflearn.partB import verdicts
from selflearn.partB.pipeline import PipelineConfig, parse_choices, parse_train_seeds
from selflearn.runs import stats
from selflearn.runs.store import ResultsStore, config_key

from tiny_demo import TINY_TRAIN

VALIDATION = 10_000


def tiny(out, **over) -> PipelineConfig:
    base = dict(out=str(out), episodes=2, collect_sims=6, data_sizes=(2,), eval_sims=(10, 30), eval_episodes=3,
                study_sims=(), trajectory_sims=10, train=TINY_TRAIN, train_seeds=(0, 1), workers=1, progress=False,
                validation_seed=VALIDATION, validation_episodes=2, validation_sims=(10,))
    return PipelineConfig(**{**base, **over})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One tiny run choosing the policy phase and c on validation seeds; every call of the evaluator is
    watched: which seeds it ran, and which seeds the store held when a validation call was made."""
    import torch

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("pgp-seeds") / "run"
    calls = []
    real = planning.evaluate

    def watch(store, configs, *a, description="", **k):
        held = {int(r["config"]["seed"]) for r in store.rows(planning.KIND)}
        calls.append((description, sorted({int(c["seed"]) for c in configs}), held))
        return real(store, configs, *a, description=description, **k)

    mp = pytest.MonkeyPatch()
    mp.setattr(planning, "evaluate", watch)
    try:
        cfg = tiny(out, choose=("policy-phase", "c"))
        result = pipeline.run_pipeline(cfg, log=lambda *_: None, command="selflearn pgp run --tiny")
    finally:
        mp.undo()
    return out, cfg, result, calls


def test_each_training_seed_has_its_models_and_its_own_store_keys(run):
    out, cfg, _, _ = run
    for seed in (0, 1):
        for m in ("pgp", "sf-pgp", "igp"):
            assert (out / "models" / f"seed-{seed}" / m / "model.safetensors").is_file(), (seed, m)
            # the other policy phase's candidate (the domain's default is off on light-dark)
            assert (out / "models" / f"seed-{seed}" / "policy-phase-on" / m / "model.safetensors").is_file()
    record = json.loads((out / "run.json").read_text())
    learned = [g for g in record["sweep"] if g["config"]["planner"] == "pgp"]
    by_seed = {}
    for g in learned:
        by_seed.setdefault(g["train_seed"], set()).add(g["config"]["model"])
    assert sorted(by_seed) == [0, 1] and all(len(v) == 1 for v in by_seed.values())
    assert by_seed[0] != by_seed[1], "the two seeds' models are two models to the store"
    sweep = pipeline.groups_from_record(record["sweep"], out)
    keys = [config_key(c) for c in pipeline.flat(sweep)]
    assert len(keys) == len(set(keys)) == (1 + 3 * 2) * 2 * 3   # pomcpow + 3 learned x 2 seeds, 2 budgets, 3 seeds
    with ResultsStore(out / "results.sqlite") as store:
        assert set(keys) <= store.finished_keys(planning.KIND)


def test_the_pooled_verdict_is_the_per_seed_mean_over_training_seeds(run):
    """The pooled table holds, per evaluation seed, the mean success over the two models; the report's claim
    'PGP@10 >= POMCPOW@30' is the paired bootstrap of exactly that, computed here by hand from the rows."""
    out, cfg, result, _ = run
    record = json.loads((out / "run.json").read_text())
    sweep = pipeline.groups_from_record(record["sweep"], out)
    with ResultsStore(out / "results.sqlite") as store:
        rows = {r["key"]: r["result"] for r in store.rows(planning.KIND)}
        pooled = verdicts.pool([verdicts.outcomes(store, [c for s, _, cs in sweep if s in (None, k) for c in cs])
                                for k in (0, 1)])
    pgp = {k: {c["seed"]: float(rows[config_key(c)]["success"]) for s, _, cs in sweep if s == k for c in cs
               if c["planner"] == "pgp" and c["params"]["sims"] == 10} for k in (0, 1)}
    base = {c["seed"]: float(rows[config_key(c)]["success"]) for s, _, cs in sweep if s is None for c in cs
            if c["planner"] == "pomcpow" and c["params"]["sims"] == 30}
    seeds = [0, 1, 2]
    mean = np.array([(pgp[0][i] + pgp[1][i]) / 2 for i in seeds])
    assert [pooled[("pgp", 10)][i]["success"] for i in seeds] == list(mean)
    assert [pooled[("pgp", 10)][i]["per_seed"] for i in seeds] == [[pgp[0][i], pgp[1][i]] for i in seeds]
    assert pooled[("pomcpow", 30)][0]["success"] == base[0] and "pooled" not in pooled[("pomcpow", 30)][0]
    by_hand = stats.verdict(stats.success_difference(mean, np.array([base[i] for i in seeds])), True, 100.0, "points")
    claim = next(c for c in result["claims"] if c["claim"].startswith("target: PGP with 10 simulations"))
    assert claim["verdict"] == str(by_hand)
    assert "mean over 2 training seeds" in claim["measured"] and "pgp@10 per training seed" in claim["measured"]
    report = (out / "report.md").read_text()
    assert "## Success rate per training seed" in report and "| seed 0 % | seed 1 % | mean % |" in report


def test_the_pool_averages_successes_and_keeps_steps_of_the_successes():
    table = lambda succ, steps: {("pgp", 10): {i: dict(success=s, steps=t, **{"return": 1.0 * s})  # noqa: E731
                                               for i, (s, t) in enumerate(zip(succ, steps))},
                                 ("pomcpow", 10): {i: dict(success=i % 2 == 0, steps=9, **{"return": 0.0})
                                                   for i in range(3)}}
    a, b = table([True, False, True], [4, 30, 6]), table([True, True, False], [8, 10, 30])
    pooled = verdicts.pool([a, b])
    assert [pooled[("pgp", 10)][i]["success"] for i in range(3)] == [1.0, 0.5, 0.5]
    assert [pooled[("pgp", 10)][i]["steps"] for i in range(3)] == [6.0, 10.0, 6.0]
    assert pooled[("pomcpow", 10)] is a[("pomcpow", 10)]
    assert verdicts.per_seed_rates(pooled, ("pgp", 10)) == pytest.approx([2 / 3, 2 / 3])
    assert verdicts.pool([a]) is a  # one training seed: the table as it is (McNemar and all)
    single = verdicts.success_claim(a, ("pgp", 10), ("pomcpow", 10), "x")
    assert "McNemar" in single["verdict"] and "training seed" not in single["measured"]


def test_choices_are_made_on_validation_seeds_only(run):
    out, cfg, _, calls = run
    validation = [c for c in calls if c[0].startswith("validation")]
    assert [c[0] for c in validation] == ["validation: policy phase", "validation: c"]
    for _, seeds, held in validation:
        assert seeds == [VALIDATION, VALIDATION + 1]
        assert all(s >= VALIDATION for s in held), "no evaluation episode in the store when a choice is made"
    evaluation = [c for c in calls if not c[0].startswith("validation")]
    assert evaluation and all(max(seeds) < VALIDATION for _, seeds, _ in evaluation)
    record = json.loads((out / "run.json").read_text())
    choices = record["choices"]
    assert choices["seeds"] == [VALIDATION, VALIDATION + 1] and set(choices["policy_phase"]) == {"pgp", "sf-pgp", "igp"}
    assert set(choices["c"]) == {"pgp", "sf-pgp"} and [x["value"] for x in choices["candidates"]["pgp c"]] == [5.0, 10.0]
    with ResultsStore(out / "results.sqlite") as store:
        stored = {int(r["config"]["seed"]) for r in store.rows(planning.KIND)}
    assert stored == {0, 1, 2, VALIDATION, VALIDATION + 1}  # the evaluation's and the validation's, nothing else
    report = (out / "report.md").read_text()
    assert "## Selection apart from evaluation" in report and "seeds 10000..10001" in report
    # the evaluated models are those of the chosen phase, with the chosen c
    sweep = pipeline.groups_from_record(record["sweep"], out)
    for s, mdir, configs in sweep:
        if s is not None:
            p = configs[0]["planner"]
            assert ("policy-phase-on" in str(mdir)) == choices["policy_phase"][p]
            if p in choices["c"]:
                assert all(c["params"]["c"] == choices["c"][p] for c in configs)


def test_the_report_is_regenerated_from_the_run_files_byte_for_byte(run, tmp_path):
    """`selflearn pgp report` rebuilds report.md and summary.json from run.json, the store, timings.json and
    guided_cost.json alone: the models, the data and the figures of the run are not needed."""
    import shutil

    from clirun import run_cli

    out, _, _, _ = run
    copy = tmp_path / "committed"
    copy.mkdir()
    for name in ("run.json", "results.sqlite", "timings.json", "guided_cost.json"):
        shutil.copy(out / name, copy / name)
    for png in out.glob("training_*.png"):  # the report's own figures, committed beside it
        shutil.copy(png, copy / png.name)
    code, _, err = run_cli(["pgp", "report", "--out", str(copy)])
    assert code == 0, err
    assert (copy / "report.md").read_bytes() == (out / "report.md").read_bytes()
    assert (copy / "summary.json").read_bytes() == (out / "summary.json").read_bytes()
    assert (copy / "sweep.png").is_file() and (copy / "trajectory_pomcpow_seed0.png").is_file()
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run_cli(["pgp", "report", "--out", str(empty)])
    assert code != 0 and "holds no run.json" in err and len(err.strip().splitlines()) == 1, err


def test_a_rerun_reuses_every_model_and_episode(run):
    out, cfg, _, _ = run
    before = (out / "report.md").read_bytes()
    lines, ran = [], []
    real = planning.evaluate

    def count(store, configs, *a, **k):
        summary = real(store, configs, *a, **k)
        ran.append(summary.ran)
        return summary

    mp = pytest.MonkeyPatch()
    mp.setattr(planning, "evaluate", count)
    mp.setattr(pipeline, "_train_parallel", lambda todo, *a: pytest.fail(f"trained again: {todo}") if todo else iter(()))
    try:
        pipeline.run_pipeline(cfg, log=lines.append, command="selflearn pgp run --tiny")
    finally:
        mp.undo()
    assert ran and not any(ran)
    assert sum("reusing" in line for line in lines) >= 12
    # the same run again: the same page but for the time it was generated
    strip = lambda b: [x for x in b.decode().splitlines() if not x.startswith("Generated by")]  # noqa: E731
    assert strip((out / "report.md").read_bytes()) == strip(before)


def test_a_run_folder_of_one_seed_keeps_its_models(tmp_path):
    """A folder made before training seeds (models/pgp ...) keeps them as the models of their seed."""
    from selflearn.pgp.checkpoint import Checkpoint, save_checkpoint
    from selflearn.pgp.networks import GuideModel, NetConfig

    models = tmp_path / "models"
    net = NetConfig(d_model=16, n_layers=1, n_heads=1, d_ff=32, max_len=32, head_hidden=16, vae_hidden=16, latent_dim=4)
    save_checkpoint(Checkpoint(method="pgp", model=GuideModel(net), train={"seed": 0}), models / "pgp")
    assert pipeline.model_roots(models, (0, 1, 2)) == {0: models, 1: models / "seed-1", 2: models / "seed-2"}
    assert pipeline.model_roots(tmp_path / "new", (0, 1)) == {0: tmp_path / "new" / "seed-0", 1: tmp_path / "new" / "seed-1"}


@pytest.mark.parametrize("text, words", [("", "give one or more"), ("0,x", "expected whole numbers"),
                                         ("0,1,0", "repeats 0"), ("-1", "must be in 0.."), (" , ", "give one or more")])
def test_bad_training_seeds_are_one_line(text, words):
    with pytest.raises(UserError, match=words) as err:
        parse_train_seeds(text)
    assert "\n" not in str(err.value)


def test_bad_choices_and_overlapping_validation_seeds_are_refused(tmp_path):
    assert parse_train_seeds("2,0") == (2, 0) and parse_choices("c,policy-phase") == ("policy-phase", "c")
    assert parse_choices("") == ()
    with pytest.raises(UserError, match="unknown phase"):
        parse_choices("phase")
    with pytest.raises(UserError, match="overlaps the evaluation's seeds 0..99"):
        PipelineConfig(out=str(tmp_path), choose=("c",), validation_seed=50).check()
    with pytest.raises(UserError, match="overlaps the collection's seeds"):
        PipelineConfig(out=str(tmp_path), choose=("c",), validation_seed=100_050).check()
    with pytest.raises(UserError, match="--param c=... fixes it"):
        PipelineConfig(out=str(tmp_path), choose=("c",), params={"c": 5.0}).check()
    with pytest.raises(UserError, match="--policy-phase/--no-policy-phase fixes it"):
        PipelineConfig(out=str(tmp_path), choose=("policy-phase",), train={"policy_phase": True}).check()
    PipelineConfig(out=str(tmp_path), validation_seed=50).check()  # no choice: the validation seeds are unused


def test_the_cli_refuses_bad_training_seeds_in_one_line(tmp_path):
    from clirun import run_cli

    for argv, words in ((["--train-seeds", "1,1", "--quick"], "repeats 1"), (["--train-seeds", ""], "give one or more"),
                        (["--choose", "everything"], "unknown everything"),
                        (["--choose", "c", "--validation-seed", "0"], "overlaps the evaluation's seeds")):
        code, _, err = run_cli(["pgp", "run", "--out", str(tmp_path / "r"), *argv])
        assert code != 0 and words in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert not (tmp_path / "r").exists()
