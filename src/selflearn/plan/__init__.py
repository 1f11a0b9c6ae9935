"""Part B search: the POMDP model interface, particle beliefs, POMCPOW with pluggable guidance.

* :mod:`selflearn.plan.model`: the model protocol (a new domain is one small file; ``docs/planning.md``)
* :mod:`selflearn.plan.belief`: weighted particles and the bootstrap filter (deprivation remedy)
* :mod:`selflearn.plan.pomcpow`: the planner, its parameter struct and tree nodes
* :mod:`selflearn.plan.guide`: the guide interface (what a learned guide implements) and the random guide
* :mod:`selflearn.plan.history`: simulated and executed histories as padded numpy arrays
* :mod:`selflearn.plan.episode`: one seeded episode (plan, execute, filter, record)

Nothing here imports torch. Domains are looked up by name with :func:`get_domain`.
"""

from __future__ import annotations

from importlib import import_module

from selflearn.errors import unknown

#: domain name -> "module:attribute" of a Domain class (imported on first use)
DOMAINS: dict[str, str] = {
    "lightdark": "selflearn.envs.lightdark:LightDarkDomain",
}


def get_domain(name: str):
    """A Domain instance by name; an unknown name is one clear UserError."""
    if name not in DOMAINS:
        raise unknown("domain", name, DOMAINS)
    module, attr = DOMAINS[name].split(":")
    return getattr(import_module(module), attr)()


__all__ = ["DOMAINS", "get_domain"]
