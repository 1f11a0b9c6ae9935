"""Why unguided POMCPOW's fetch episodes end in an infeasible action (issue 27 item 6): a replay of each such
episode of a sweep store, and the executed action that failed classified against the truth and the belief.

    python -m selflearn.partB.fetch_causes docs/results/fetch-known/unguided.sqlite --domain fetch-known [--sims 100]
    python -m selflearn.partB.fetch_report STORE --domain D --sweep --causes --out DIR   # the same, in the page

Every episode of the store at ``--sims`` simulations per step that ended in an infeasible action is run
again with its stored configuration (the same seed, settings and world: an episode is a function of
them), keeping its beliefs; a replay that does not end as the stored episode did is counted and left out.
The last executed action (the one that failed) is classified:

* ``PICK of the hidden target``: the point lies on the target's top face in the true state and the target
  shows no pixel in the image the planner had (it picked where a particle put the hidden target);
* ``PICK of the visible target`` / ``PICK of a non-target``: the point lies on that object's top face in the
  true state (the pick failed there: an edge, a blocked corridor);
* ``PICK off the objects``: no object's top face holds the point in the true state; split by the object
  that the most belief weight puts under the point (among the particles that put one there): the hidden
  target (a pick where the belief guessed the target to be), a visible object (the belief misplaced its
  edge; "another family" where less than half the belief's weight gives that object its true shape
  family), or none (no particle has an object there);
* ``PLACE``: a placement blocked in the true state.

Beside each class: how many, and the weighted share of the belief b_t in which the same action was
feasible (the analytic model on every particle): the median, and how many were feasible in at least 90 % of
the belief (the belief was wrong, not the search) or in at most 10 % (a gamble the search chose); for the
picks off the objects, the share of them where the belief put most of its weight on another shape family
than the true object's. The replay uses the code as it is: a replay that differs from the store (the code
changed since the store was made) is reported, and the page then says the store is stale.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

CLASSES = ("PICK of the hidden target", "PICK of the visible target", "PICK of a non-target",
           "PICK off the objects: the belief's hidden target",
           "PICK off the objects: a visible object in the belief, another family",
           "PICK off the objects: a visible object in the belief", "PICK off the objects: nothing in the belief",
           "PLACE")
#: the shares of the belief that count as "the belief held it feasible" and "a gamble"
SURE, GAMBLE = 0.9, 0.1


def feasible_share(belief, a: np.ndarray) -> float:
    """The weighted share of the belief's particles in which action ``a`` is not infeasible."""
    from selflearn.envs.fetch.scene import FAIL_INFEASIBLE, global_fields
    from selflearn.envs.fetch.transition import transition

    P = np.asarray(belief.particles, dtype=float)
    SP, _ = transition(P, np.broadcast_to(np.asarray(a, dtype=float), (len(P), len(a))))
    ok = global_fields(SP)[:, 2] != FAIL_INFEASIBLE
    return float(np.asarray(belief.weights, dtype=float) @ ok)


def picked_object(s: np.ndarray, x: float, y: float) -> int:
    """The present object whose top face holds (x, y) highest in state ``s`` (-1: none)."""
    from selflearn.envs.fetch.geometry import point_on_top, world_parts
    from selflearn.envs.fetch.guide import present_objects
    from selflearn.envs.fetch.scene import P3, X, Y, base_z, objects

    O = objects(s)
    on = point_on_top(world_parts(O), np.array([x]), np.array([y]))          # (n objects,)
    present = np.zeros(len(O), dtype=bool)
    present[present_objects(s)] = True
    on &= present
    if not on.any():
        return -1
    return int(np.argmax(np.where(on, base_z(O[:, X], O[:, Y]) + 2 * O[:, P3], -np.inf)))


def classify(s: np.ndarray, a: np.ndarray, o: np.ndarray, image: int, belief) -> str:
    """The class of the failed action ``a`` in the true state ``s``, with ``o`` the image the planner had
    and ``belief`` its belief then."""
    from selflearn.envs.fetch.scene import FAM, PLACE, objects

    if int(round(a[0])) == PLACE:
        return "PLACE"
    labels = np.asarray(o[image * image: 2 * image * image])
    target_seen = bool(np.any(np.rint(labels) == 1))           # label k + 1 = object k; the target is object 0
    k = picked_object(s, a[1], a[2])
    if k > 0:
        return "PICK of a non-target"
    if k == 0:
        return "PICK of the visible target" if target_seen else "PICK of the hidden target"
    w = np.asarray(belief.weights, dtype=float)
    under = np.array([picked_object(p, a[1], a[2]) for p in np.asarray(belief.particles, dtype=float)])
    mass = {j: float(w[under == j].sum()) for j in np.unique(under) if j >= 0}
    j = max(mass, key=mass.get) if mass else -1            # the object the belief most often puts there
    if j >= 0:
        fams = objects(np.asarray(belief.particles, dtype=float))[:, j, FAM]
        true_fam = objects(s)[j, FAM]
        shape_wrong = float(w[fams == true_fam].sum()) < 0.5
    else:
        shape_wrong = False
    if j == 0 and not target_seen:
        return "PICK off the objects: the belief's hidden target"
    if j < 0:
        return "PICK off the objects: nothing in the belief"
    return "PICK off the objects: a visible object in the belief" + (", another family" if shape_wrong else "")


def ended_infeasible(result: dict) -> bool:
    """Whether a stored episode (its metrics) ended in an infeasible action (the last true state's global
    fields; the endings of ``fetch_report``, which imports this module)."""
    from selflearn.envs.fetch.scene import FAIL_INFEASIBLE, FAILURE

    _, status, failure = result["path"][-1][-3:]
    return int(status) == FAILURE and int(failure) == FAIL_INFEASIBLE


def analyse(stored: list[dict], domain: str, sims: int = 100) -> dict:
    """Replay the ``plan_episode`` rows ``stored`` of unguided POMCPOW on ``domain`` at ``sims`` simulations per
    step that ended in an infeasible action, and classify each failed action (``classify``)."""
    from selflearn.plan import get_domain
    from selflearn.plan.episode import run_episode

    rows = [r for r in stored if r["status"] == "ok" and r["config"]["domain"] == domain
            and r["config"]["planner"] == "pomcpow" and int(r["config"]["params"]["sims"]) == sims]
    failed = sorted((r for r in rows if ended_infeasible(r["result"])), key=lambda r: r["config"]["seed"])
    dom = get_domain(domain)
    shares: dict[str, list[float]] = defaultdict(list)
    seeds: dict[str, list[int]] = defaultdict(list)
    differ = []
    for r in failed:
        c = r["config"]
        ep = run_episode(dom, int(c["seed"]), c["params"], None, int(c.get("n_particles", 100)), keep_beliefs=True,
                         problem_options=c.get("problem_options"))
        if ep.steps != r["result"]["steps"] or ep.success or not ended_infeasible(ep.metrics()):
            differ.append(int(c["seed"]))
            continue
        t = ep.steps - 1
        image = int(round(((len(ep.observations[t]) - 1) / 2) ** 0.5))   # o = depth, labels (image^2 each), flag
        cls = classify(ep.states[t], ep.actions[t], ep.observations[t], image, ep.beliefs[t])
        shares[cls].append(feasible_share(ep.beliefs[t], ep.actions[t]))
        seeds[cls].append(int(c["seed"]))
    return dict(domain=domain, sims=sims, episodes=len(rows), infeasible=len(failed),
                replayed=len(failed) - len(differ), replay_differs=differ,
                classes={k: dict(n=len(shares[k]), median_share=float(np.median(shares[k])) if shares[k] else None,
                                 sure=int(sum(x >= SURE for x in shares[k])),
                                 gamble=int(sum(x <= GAMBLE for x in shares[k])), seeds=seeds[k]) for k in CLASSES})


def markdown(res: dict) -> list[str]:
    """The analysis (``analyse``) as markdown: the table and what it says, in sentences made from it."""
    n = res["replayed"]
    if res["infeasible"] == 0:
        return [f"No episode ended in an infeasible action at {res['sims']} simulations per step."]
    lines = [f"| executed action that failed | episodes | share of the {n} replayed | belief share where it was "
             f"feasible (median) | feasible in >= {100 * SURE:.0f} % of the belief | in <= {100 * GAMBLE:.0f} % "
             "(a gamble) |", "|---|---|---|---|---|---|"]
    C = res["classes"]
    for k in CLASSES:
        c = C[k]
        med = "–" if c["median_share"] is None else f"{100 * c['median_share']:.0f} %"
        lines.append(f"| {k} | {c['n']} | {100 * c['n'] / max(n, 1):.0f} % | {med} | {c['sure']} | {c['gamble']} |")
    lines.append("")
    if res["replay_differs"]:
        lines.append(f"**{len(res['replay_differs'])} of the {res['infeasible']} episodes replay differently** (seeds "
                     f"{', '.join(map(str, res['replay_differs']))}): the code changed since the store was made, and "
                     "they are left out.")
    top = max(CLASSES, key=lambda k: C[k]["n"])
    visible = [k for k in CLASSES if k.startswith("PICK off the objects: a visible object")]
    off_visible = sum(C[k]["n"] for k in visible)
    family = C["PICK off the objects: a visible object in the belief, another family"]["n"]
    sure = sum(C[k]["sure"] for k in CLASSES)
    gamble = sum(C[k]["gamble"] for k in CLASSES)
    lines.append(
        f"The largest class: {top} ({C[top]['n']} of {n}). {off_visible} of {n} failed actions were PICKs at "
        f"a point where the belief put a visible object that the true scene does not have there ({family} of them "
        f"with less than half the belief's weight on the object's true shape family); {sure} of the {n} were feasible "
        f"in >= {100 * SURE:.0f} % of the belief (the belief was wrong, not the search) and {gamble} in <= "
        f"{100 * GAMBLE:.0f} % (a gamble the search chose); "
        f"{C['PICK off the objects: the belief' + chr(39) + 's hidden target']['n']} were picks where the belief "
        f"guessed the hidden target to be, {C['PLACE']['n']} were PLACEs.")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("--domain", default="fetch-known", choices=["fetch-known", "fetch-unknown"])
    ap.add_argument("--sims", type=int, default=100)
    args = ap.parse_args()
    import torch

    from selflearn.partB import evaluator as P
    from selflearn.runs.store import ResultsStore

    torch.set_num_threads(1)
    with ResultsStore(args.store, readonly=True) as st:
        stored = st.rows(P.KIND)
    start = time.perf_counter()
    res = analyse(stored, args.domain, args.sims)
    print(f"{args.domain}, {args.sims} simulations per step: {res['infeasible']} of {res['episodes']} episodes ended "
          f"in an infeasible action, {res['replayed']} replayed alike ({time.perf_counter() - start:.0f} s)")
    print("\n".join(markdown(res)))
    print(json.dumps(res))


if __name__ == "__main__":
    from selflearn.core.errors import run_module

    run_module(main, "fetch_causes")
