"""The paper's OU / OUA noise study (section 5.3.2, Figures 6 and 7).

Only the noise is recorded, no agent: an Ornstein-Uhlenbeck process (mu = 0, start value 0, dt = 1) for
three (theta, sigma) settings, theta < sigma (0.15, 0.3: the paper's top graph), theta > sigma and
theta = sigma, and the OU Annealed process (OUA: the OU output times a factor that falls linearly from
1 to 0 over the trace). The paper's networks output in [-1, 1], so the recorded values are clipped to
that range, which is where "values near the range boundaries" come from.

The processes themselves are ``selflearn.rl.explore`` (``ou_trace``); this module only picks the
settings, runs them as grid cells and summarises each trace:

* ``frac_near_zero``: share of steps with |x| < 0.2;
* ``frac_near_bounds``: share of steps with |x| > 0.8;
* ``mean_abs_first`` / ``mean_abs_last``: mean |x| over the first and last 10 % of the trace (OUA's
  annealing shows as a drop; the paper notes the OU memory makes the output climb again locally).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from selflearn.rl.explore import ou_trace

OU_STEPS = 3000

# name -> (theta, sigma, annealed)
OU_SETTINGS: dict[str, tuple[float, float, bool]] = {
    "OU theta<sigma": (0.15, 0.3, False),
    "OU theta>sigma": (0.3, 0.1, False),
    "OU theta=sigma": (0.3, 0.3, False),
    "OUA theta<sigma": (0.15, 0.3, True),
}


def ou_configs(steps: int = OU_STEPS, seed: int = 0) -> list[dict[str, Any]]:
    """The study's cells, one per process (grid configs of kind ``partA``)."""
    return [dict(protocol="ou-study", name=name, theta=theta, sigma=sigma, annealed=annealed, steps=steps, seed=seed)
            for name, (theta, sigma, annealed) in OU_SETTINGS.items()]


def ou_cell(config: dict[str, Any]) -> dict[str, Any]:
    """Record one process's noise over ``steps`` steps and summarise it (JSON-able)."""
    steps = int(config["steps"])
    raw = ou_trace(steps, theta=config["theta"], sigma=config["sigma"], seed=int(config["seed"]),
                   anneal_steps=steps if config["annealed"] else None)
    x = np.clip(raw, -1.0, 1.0)  # the networks' output range [-1, 1]
    tenth = max(steps // 10, 1)
    return dict(theta=config["theta"], sigma=config["sigma"], annealed=bool(config["annealed"]),
                trace=np.round(x, 4).tolist(),
                frac_near_zero=float(np.mean(np.abs(x) < 0.2)), frac_near_bounds=float(np.mean(np.abs(x) > 0.8)),
                mean_abs_first=float(np.mean(np.abs(x[:tenth]))), mean_abs_last=float(np.mean(np.abs(x[-tenth:]))),
                std=float(np.std(x)))
