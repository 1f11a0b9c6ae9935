"""Why fetch episodes end in an infeasible action (``partB.fetch_causes``): the classes of a failed action on
constructed scenes, and the replay of stored episodes (alike, and a stale row found out)."""

from __future__ import annotations

import numpy as np
import pytest

from selflearn.envs.fetch.scene import FAM, PICK, PLACE, X, Y, objects
from selflearn.envs.fetch.unknown import FetchUnknownDomain
from selflearn.partB import fetch_causes as F
from selflearn.plan.belief import ParticleBelief

IMAGE = 32


def _scene(seed: int = 0) -> np.ndarray:
    _, s = FetchUnknownDomain().sample_problem(np.random.default_rng(seed))
    return np.asarray(s, dtype=float)


def _obs(target_seen: bool) -> np.ndarray:
    o = np.zeros(2 * IMAGE * IMAGE + 1)
    o[IMAGE * IMAGE + 5] = 1.0 if target_seen else 2.0          # one pixel of object 0 (label 1) or object 1
    return o


def _belief(states: list[np.ndarray]) -> ParticleBelief:
    return ParticleBelief(np.stack(states), np.full(len(states), 1.0 / len(states)))


def _moved(s: np.ndarray, k: int, x: float, y: float, family: float | None = None) -> np.ndarray:
    s = s.copy()
    O = objects(s)
    O[k, X], O[k, Y] = x, y
    if family is not None:
        O[k, FAM] = family
    return s


def test_the_classes_of_a_failed_action_on_constructed_scenes():
    s = _scene()
    O = objects(s)
    b = _belief([s])
    at = lambda k: np.array([PICK, O[k, X], O[k, Y], 0.0])                  # noqa: E731
    assert F.classify(s, at(0), _obs(True), IMAGE, b) == "PICK of the visible target"
    assert F.classify(s, at(0), _obs(False), IMAGE, b) == "PICK of the hidden target"
    assert F.classify(s, at(1), _obs(True), IMAGE, b) == "PICK of a non-target"
    assert F.classify(s, np.array([PLACE, 0.5, 0.2, 0.0]), _obs(True), IMAGE, b) == "PLACE"
    x, y = 0.42, -0.22                                                     # on the shelf, off every object
    assert F.picked_object(s, x, y) == -1
    off = np.array([PICK, x, y, 0.0])
    assert F.classify(s, off, _obs(True), IMAGE, b) == "PICK off the objects: nothing in the belief"
    there = _belief([_moved(s, 1, x, y)] * 3 + [s])                       # 3/4 of the belief put object 1 there
    assert F.picked_object(there.particles[0], x, y) == 1
    assert F.classify(s, off, _obs(True), IMAGE, there) == "PICK off the objects: a visible object in the belief"
    other = (O[1, FAM] + 1) % 3
    wrong = _belief([_moved(s, 1, x, y, other)] * 3 + [s])
    assert F.classify(s, off, _obs(True), IMAGE, wrong) == ("PICK off the objects: a visible object in the belief, "
                                                            "another family")
    hidden = _belief([_moved(s, 0, x, y)] * 3 + [s])
    assert F.classify(s, off, _obs(False), IMAGE, hidden) == "PICK off the objects: the belief's hidden target"
    assert F.feasible_share(_belief([s]), at(1)) in (0.0, 1.0)


def _stored(seeds: range) -> list[dict]:
    from selflearn.partB import evaluator as P

    configs = P.plan_configs("fetch-unknown", "pomcpow", [1], len(seeds), seeds.start,
                             P.parse_params(P.domain_defaults("fetch-unknown")), n_particles=20, world="analytic")
    return [{"status": "ok", "config": c, "result": P.plan_episode_job(c)} for c in configs]


def test_replayed_episodes_are_classified_and_a_stale_row_is_found_out():
    from selflearn.partB.fetch_report import ending, sweep_markdown

    stored = _stored(range(0, 8))
    n_inf = sum(ending(r["result"]) == "infeasible" for r in stored)
    assert n_inf >= 2, "1 simulation per step on fetch-unknown: most episodes end in an infeasible action"
    res = F.analyse(stored, "fetch-unknown", sims=1)
    assert res["episodes"] == 8 and res["infeasible"] == n_inf
    assert res["replayed"] == n_inf and res["replay_differs"] == []        # an episode is a function of its config
    assert sum(c["n"] for c in res["classes"].values()) == n_inf
    for c in res["classes"].values():
        assert c["sure"] + c["gamble"] <= c["n"] and len(c["seeds"]) == c["n"]
    text = "\n".join(F.markdown(res))
    assert f"share of the {n_inf} replayed" in text and "The largest class" in text
    stale = [dict(r, result=dict(r["result"], steps=r["result"]["steps"] + 1)) if ending(r["result"]) == "infeasible"
             else r for r in stored]
    bad = F.analyse(stale, "fetch-unknown", sims=1)
    assert bad["replayed"] == 0 and len(bad["replay_differs"]) == n_inf
    assert "replay differently" in "\n".join(F.markdown(bad))
    page = sweep_markdown(stored, "fetch-unknown", causes=res)
    assert "## Why the infeasible endings, at 1 simulations per step" in page


def test_no_infeasible_ending_says_so():
    res = F.analyse([], "fetch-known", sims=100)
    assert res["infeasible"] == 0 and F.markdown(res) == [
        "No episode ended in an infeasible action at 100 simulations per step."]


def test_bad_input_is_one_line_and_status_2(tmp_path):
    import subprocess
    import sys

    missing = subprocess.run([sys.executable, "-m", "selflearn.partB.fetch_causes", str(tmp_path / "none.sqlite")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "Traceback" not in missing.stderr
    assert missing.stderr.strip().splitlines() == [
        f"fetch_causes: error: results store {str(tmp_path / 'none.sqlite')!r} does not exist; give the store a run wrote"]
    domain = subprocess.run([sys.executable, "-m", "selflearn.partB.fetch_causes", "x.sqlite", "--domain", "lightdark"],
                            capture_output=True, text=True)
    assert domain.returncode == 2 and "invalid choice: 'lightdark'" in domain.stderr
