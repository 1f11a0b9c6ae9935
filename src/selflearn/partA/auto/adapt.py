"""What ``selflearn auto`` characterises, it uses: four adaptations of the paper's defaults to the env, each
a pure function of the characterisation (``characterise.py``: the spaces and the seeded random-action
probe) that returns its value, the run keys it sets and its evidence, in one line.

* **discount** (``discount``): the effective horizon 1/(1 - gamma) set to T/5 for an episode limit of T
  steps, clipped to [0.9, 0.995] (CartPole's and Acrobot's 500 steps: 0.99; MountainCar's and Pendulum's
  200: 0.975; MountainCarContinuous's 999: 0.995; PointReach's 50: 0.9). No limit: 0.99. The paper's
  0.98 was chosen for bit-flip and its 300-step pendulum; a fixed discount either cannot see a 500-step
  episode's end or over-weights a 50-step one's.
* **reward scale** (``reward_scale``): the size of a return the network has to fit, estimated as the
  probe's root-mean-square reward r times the horizon 1/(1 - gamma); above ``RETURN_TARGET`` (100) the
  training rewards are multiplied by ``RETURN_TARGET / (r / (1 - gamma))`` (two significant figures), so
  that Q-values and critics learn targets of at most about 100. Never scaled up (a reward that is mostly
  zero, such as MountainCarContinuous's, has a small RMS and a rare large payoff), never for a
  goal-conditioned env (HER's relabelled rewards keep the env's units) nor for selflearn's own env aliases
  (their rewards are the paper's). On the suite: Pendulum-v1 (RMS about 6, horizon 40) gets about 0.4;
  CartPole (1 x 100), Acrobot and MountainCar (1 x 100 and 1 x 40) keep their rewards. The greedy
  evaluations (the race's scores, the final test, ``selflearn play``) always see the env's own reward.
* **observation scaling** (``observation_scaling``): per dimension of a flat ``Box`` observation, where
  its magnitude is far from 1 (outside [0.1, 10]): a bounded dimension is mapped from [low, high] to
  [-1, 1]; an unbounded one (an infinite bound, or one beyond 1e6) is standardised by the probe's mean and
  standard deviation. Dimensions within [0.1, 10] are left alone (an MLP with Adam handles them; CartPole's
  unbounded velocities, probe std 0.3-1, stay as they are). On the suite: MountainCar's velocity (+-0.07)
  and Acrobot's angular velocities (+-12.6, +-28.3) are mapped to [-1, 1].
* **exploration schedule** (``exploration_schedule``): epsilon (EG, EGC) and the OUA scale decay over a
  share of the winner's own run (its race rungs plus its final training): 20% for a non-shaped reward
  (the policy must stumble on the rare payoff: MountainCar, CartPole's survival bonus), 10% for a shaped
  one; at least 1000 steps. The paper's 5000 (EG) and 10000 (OUA) steps were set for its budgets. OU's
  noise is constant and keeps its defaults.

Reward and observation scaling change the env the agent lives in: the run's env becomes the ``scaled``
alias over the Gymnasium id (``selflearn.envs.scaled``), which a saved agent's config names, so
``selflearn play`` and ``export`` rebuild the same observations. Each adaptation can be switched off
(``disabled``; ``selflearn auto --no-adapt reward,observation``), which leaves the paper's default and says so:
the ablations of ``benchmarks/auto.py`` measure each one.

Which thresholds are right is a measurement this module does not make: ``RETURN_TARGET``, the [0.1, 10]
band and the 10% / 20% shares are round first choices; ``benchmarks/auto.py --sides auto,auto-no-reward,
auto-no-observation,auto-no-exploration,auto-no-discount`` measures each against the full set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from selflearn.partA.auto.characterise import Characterisation

ADAPTATIONS = ("discount", "reward", "observation", "exploration")
PAPER_GAMMA = 0.98
GAMMA_RANGE = (0.9, 0.995)
HORIZON_SHARE = 5            # effective horizon = episode limit / HORIZON_SHARE
RETURN_TARGET = 100.0        # the largest return scale (RMS reward x horizon) left unscaled
UNIT_BAND = (0.1, 10.0)      # a dimension's magnitude outside this band is scaled
UNBOUNDED = 1e6              # a bound beyond this is no bound
EXPLORE_SHARE = {"non-shaped": 0.2, "shaped": 0.1}
MIN_DECAY_STEPS = 1000
PAPER_DECAY = {"epsilon_decay_steps": 5000, "oua_decay_steps": 10_000}


@dataclass
class Adaptation:
    """One adaptation: its name, its value, the keys it sets (env keys or run keys) and its evidence."""

    name: str
    value: Any
    keys: dict[str, Any]
    evidence: str
    applied: bool = True      # False: the paper's default is kept (not needed here, or switched off)

    def line(self) -> str:
        return f"{self.name}: {self.evidence}"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": self.value, "keys": self.keys, "evidence": self.evidence,
                "applied": self.applied}


def _sig(x: float, digits: int = 2) -> float:
    """``x`` rounded to ``digits`` significant figures (readable configs, stable keys)."""
    if x == 0 or not math.isfinite(x):
        return float(x)
    return float(round(x, digits - 1 - int(math.floor(math.log10(abs(x))))))


def discount(ch: Characterisation) -> Adaptation:
    """gamma with 1 / (1 - gamma) = T / 5 for an episode limit of T steps, in [0.9, 0.995]; 0.99 without one."""
    lo, hi = GAMMA_RANGE
    limit = ch.episode_limit
    if not limit:
        return Adaptation("discount", 0.99, {"gamma": 0.99},
                          "gamma 0.99: the env has no episode limit to set the horizon by (paper default 0.98)")
    raw = 1.0 - HORIZON_SHARE / limit
    gamma = float(round(min(max(raw, lo), hi), 4))
    clip = "" if lo <= raw <= hi else f", clipped to [{lo}, {hi}]"
    return Adaptation("discount", gamma, {"gamma": gamma},
                      f"gamma {gamma:g}: episode limit {limit} steps -> effective horizon 1/(1 - gamma) = "
                      f"{limit}/{HORIZON_SHARE} = {limit / HORIZON_SHARE:g} steps{clip} (paper default {PAPER_GAMMA})")


def reward_scale(ch: Characterisation, gamma: float, gym_id: bool = True) -> Adaptation:
    """The factor on the training rewards that brings RMS reward x horizon down to ``RETURN_TARGET``."""
    if ch.goal_conditioned:
        return Adaptation("reward scale", 1.0, {}, "1 (unchanged): goal-conditioned, HER relabels rewards in the "
                          "env's units", applied=False)
    if not gym_id:
        return Adaptation("reward scale", 1.0, {}, "1 (unchanged): selflearn's own env alias keeps the paper's "
                          "rewards", applied=False)
    rms = float(ch.probe.get("reward_rms", 0.0))
    horizon = 1.0 / max(1.0 - gamma, 1e-9)
    size = rms * horizon
    seen = (f"probe RMS reward {rms:.3g} (range [{ch.probe.get('reward_min', 0):g}, {ch.probe.get('reward_max', 0):g}])"
            f" x horizon {horizon:.0f} = return scale {size:.3g}")
    if size <= RETURN_TARGET:
        return Adaptation("reward scale", 1.0, {}, f"1 (unchanged): {seen} <= {RETURN_TARGET:g}", applied=False)
    scale = _sig(RETURN_TARGET / size)
    return Adaptation("reward scale", scale, {"reward_scale": scale},
                      f"{scale:g}: {seen} > {RETURN_TARGET:g}; training rewards x {scale:g} (returns to fit of about "
                      f"{RETURN_TARGET:g}); greedy tests keep the env's rewards")


def observation_scaling(ch: Characterisation, gym_id: bool = True) -> Adaptation:
    """(shift, scale) per dimension of a flat Box observation whose magnitude is outside ``UNIT_BAND``."""
    p = ch.probe
    none = lambda why: Adaptation("observation scaling", None, {}, f"none: {why}", applied=False)  # noqa: E731
    if ch.goal_conditioned:
        return none("goal-conditioned (the goal parts and compute_reward keep the env's units)")
    if not gym_id:
        return none("selflearn's own env alias keeps the paper's observations")
    if "obs_low" not in p or "obs_mean" not in p or len(p["obs_low"]) != len(p["obs_mean"]):
        return none("not a flat Box observation")
    lo_band, hi_band = UNIT_BAND
    shift, scale, notes = [], [], []
    for i, (low, high, mean, std) in enumerate(zip(p["obs_low"], p["obs_high"], p["obs_mean"], p["obs_std"])):
        bounded = low is not None and high is not None and max(abs(low), abs(high)) <= UNBOUNDED
        if bounded:
            half, mid = (high - low) / 2.0, (high + low) / 2.0
            size = max(abs(low), abs(high))
            if half > 0 and not (lo_band <= size <= hi_band):
                shift.append(_sig(mid, 3))
                scale.append(_sig(half, 3))
                notes.append(f"dim {i} bounded [{low:.3g}, {high:.3g}] -> [-1, 1]")
                continue
        elif mean is not None and std is not None:   # unbounded, with finite probe statistics
            size = math.sqrt(mean * mean + std * std)
            if std > 0 and not (lo_band <= size <= hi_band):
                shift.append(_sig(mean, 3))
                scale.append(_sig(std, 3))
                notes.append(f"dim {i} unbounded, probe mean {mean:.3g} std {std:.3g} -> standardised")
                continue
        shift.append(0.0)
        scale.append(1.0)
    if not notes:
        return none(f"every dimension's magnitude is within [{lo_band:g}, {hi_band:g}] (bounds, or the probe's "
                    f"mean and std where unbounded)")
    return Adaptation("observation scaling", {"shift": shift, "scale": scale},
                      {"obs_shift": shift, "obs_scale": scale},
                      "; ".join(notes) + f" (the other dimensions are within [{lo_band:g}, {hi_band:g}])")


def exploration_schedule(ch: Characterisation, run_steps: int | None) -> Adaptation:
    """Epsilon and the OUA scale decay over 20% (non-shaped reward) or 10% (shaped) of the winner's run
    (``run_steps`` None: no budget yet, nothing set)."""
    share = EXPLORE_SHARE[ch.reward]
    if run_steps is None:
        return Adaptation("exploration schedule", None, {}, f"set from --budget: epsilon and the OUA scale decay over "
                          f"{100 * share:.0f}% ({ch.reward} reward) of the winner's run", applied=False)
    decay = max(MIN_DECAY_STEPS, int(round(share * run_steps)))
    return Adaptation("exploration schedule", decay, {"epsilon_decay_steps": decay, "oua_decay_steps": decay},
                      f"epsilon (EG, EGC) and the OUA scale decay over {decay} steps: {100 * share:.0f}% ({ch.reward} "
                      f"reward) of the winner's {run_steps}-step run (paper defaults {PAPER_DECAY['epsilon_decay_steps']} "
                      f"and {PAPER_DECAY['oua_decay_steps']}; OU's constant noise unchanged)")


@dataclass
class Adapted:
    """The adaptations of one env: the env keys of every run (the ``scaled`` alias where rewards or
    observations are scaled), the run keys (gamma of the default arms, the exploration schedule) and the
    adaptations themselves, in the order they are printed."""

    env_keys: dict[str, Any]
    gamma: float
    run_keys: dict[str, Any]
    items: list[Adaptation] = field(default_factory=list)

    def lines(self) -> list[str]:
        return [a.line() for a in self.items]

    def to_dict(self) -> dict[str, Any]:
        return {"env_keys": self.env_keys, "gamma": self.gamma, "run_keys": self.run_keys,
                "items": [a.to_dict() for a in self.items]}


def _off(name: str, default: Any, keys: dict[str, Any]) -> Adaptation:
    return Adaptation(name, default, keys, f"off (--no-adapt): the default {default if default is not None else 'none'}",
                      applied=False)


def adapt(ch: Characterisation, env_keys: dict[str, Any], run_steps: int | None,
          disabled: tuple[str, ...] | frozenset[str] = ()) -> Adapted:
    """Every adaptation for this env (``disabled``: names of ``ADAPTATIONS`` to leave at the default)."""
    unknown = set(disabled) - set(ADAPTATIONS)
    if unknown:
        from selflearn.core.errors import UserError

        raise UserError(f"unknown adaptation {', '.join(sorted(unknown))}; choose from {', '.join(ADAPTATIONS)}")
    env_id = str(env_keys["env"])
    from selflearn.rl.config import is_alias

    gym_id = not is_alias(env_id)
    d = discount(ch) if "discount" not in disabled else _off("discount", PAPER_GAMMA, {"gamma": PAPER_GAMMA})
    r = reward_scale(ch, d.value, gym_id) if "reward" not in disabled else _off("reward scale", 1.0, {})
    o = observation_scaling(ch, gym_id) if "observation" not in disabled else _off("observation scaling", None, {})
    e = (exploration_schedule(ch, run_steps) if "exploration" not in disabled
         else _off("exploration schedule", "paper", dict(PAPER_DECAY)))
    keys = dict(env_keys)
    if r.applied or o.applied:
        keys = {"env": "scaled", "scaled_env": env_id, **r.keys, **o.keys}
    return Adapted(keys, float(d.value), dict(e.keys), [d, r, o, e])


__all__ = ["ADAPTATIONS", "Adaptation", "Adapted", "adapt", "discount", "exploration_schedule", "observation_scaling",
           "reward_scale"]
