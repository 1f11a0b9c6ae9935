"""The registries of Part B's components: planning domains and planners (guides).

* :data:`DOMAINS`: name -> a Domain class (``name``, ``sample_problem(rng, **options) -> (model,
  true_start_state)``; see :mod:`selflearn.plan.model`). A domain module registers itself with
  ``@DOMAINS.register("lightdark", description="...")``. A user's domain is named ``module:Class``.
* :data:`PLANNERS`: name -> a guide factory ``factory(domain, params, model_dir) -> guide`` with
  ``info`` ``needs_model`` (a learned planner needs ``--model DIR``) and an optional ``validate(name,
  model_dir)`` that refuses a bad model in the driver. A learned guide module (``selflearn.pgp``)
  registers itself. A user's planner is named ``module:factory``.

This layer names no package above it: the layer that uses the registries (``experiments``) asks them
to scan ``selflearn.envs`` and ``selflearn.pgp`` (``DOMAINS.discover("selflearn.envs")``), so a new
domain or guide file there is found without editing any list. Registering imports nothing heavy: the planner layer never imports torch.
"""

from __future__ import annotations

from selflearn.registry import Registry

DOMAINS: Registry = Registry("domain")
PLANNERS: Registry = Registry("planner")

__all__ = ["DOMAINS", "PLANNERS"]
