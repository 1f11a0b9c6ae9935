"""Part B search: the POMDP model interface, particle beliefs, POMCPOW with pluggable guidance.

* :mod:`selflearn.plan.model`: the model protocol (a new domain is one small file; ``docs/planning.md``)
* :mod:`selflearn.plan.belief`: weighted particles and the bootstrap filter (deprivation remedy)
* :mod:`selflearn.plan.pomcpow`: the planner, its parameter struct and tree nodes
* :mod:`selflearn.plan.guide`: the guide interface (what a learned guide implements) and the random guide
* :mod:`selflearn.plan.history`: histories as padded numpy arrays, from recording to the learning data
* :mod:`selflearn.plan.episode`: one seeded episode (plan, execute, filter, record)
* :mod:`selflearn.plan.registry`: the DOMAINS and PLANNERS registries
* :mod:`selflearn.plan.contract`: the model protocol checked at an episode's boundaries (ContractError)
* :mod:`selflearn.plan.budget`: the planning budgets no machine can meet (simulations, particles, episodes)

Nothing here imports torch. Domains are looked up with :func:`get_domain` (a registered name or a
``module:Class`` reference); the package root (``selflearn/__init__.py``, which may name every layer)
tells :data:`DOMAINS` to discover the modules of ``selflearn.envs`` and :data:`PLANNERS` those of
``selflearn.pgp``, so the shipped ones are found from the public API.
"""

from __future__ import annotations

import inspect
from typing import Any

from selflearn.core.errors import UserError
from selflearn.plan.registry import DOMAINS, PLANNERS
from selflearn.plan import guide as _guide  # noqa: F401  (registers this layer's own planner, pomcpow)


def get_domain(name: str) -> Any:
    """A Domain instance by registered name or ``module:Class``; an unknown one is one clear UserError.

    The class is instantiated without arguments; one whose constructor needs some is a UserError too."""
    entry = DOMAINS.get(name)
    cls = entry.obj
    try:
        inspect.signature(cls).bind()
    except TypeError:
        try:
            takes = f" (it takes {inspect.signature(cls)})"
        except (TypeError, ValueError):
            takes = ""
        raise UserError(f"domain {name!r}: the class {getattr(cls, '__name__', cls)!r} must be constructible with "
                        f"no arguments{takes}; give its arguments defaults, or name a class that needs none "
                        f"(its sample_problem(rng) samples the problem)") from None
    except ValueError:  # no signature to read (a builtin): just try it
        pass
    return cls()


__all__ = ["DOMAINS", "PLANNERS", "get_domain"]
