"""Part B search: the POMDP model interface, particle beliefs, POMCPOW with pluggable guidance.

* :mod:`selflearn.plan.model`: the model protocol (a new domain is one small file; ``docs/planning.md``)
* :mod:`selflearn.plan.belief`: weighted particles and the bootstrap filter (deprivation remedy)
* :mod:`selflearn.plan.pomcpow`: the planner, its parameter struct and tree nodes
* :mod:`selflearn.plan.guide`: the guide interface (what a learned guide implements) and the random guide
* :mod:`selflearn.plan.history`: histories as padded numpy arrays, from recording to the learning data
* :mod:`selflearn.plan.episode`: one seeded episode (plan, execute, filter, record)
* :mod:`selflearn.plan.registry`: the DOMAINS and PLANNERS registries

Nothing here imports torch. Domains are looked up with :func:`get_domain` (a registered name or a
``module:Class`` reference); the layer that uses domains (``selflearn.experiments``) tells
:data:`DOMAINS` to discover the modules of ``selflearn.envs``.
"""

from __future__ import annotations

from typing import Any

from selflearn.plan.registry import DOMAINS, PLANNERS


def get_domain(name: str) -> Any:
    """A Domain instance by registered name or ``module:Class``; an unknown one is one clear UserError."""
    return DOMAINS.get(name).obj()


__all__ = ["DOMAINS", "PLANNERS", "get_domain"]
