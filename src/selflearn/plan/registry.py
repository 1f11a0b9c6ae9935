"""The registries of Part B's components: planning domains and planners (guides).

* :data:`DOMAINS`: name -> a Domain class (``name``, ``sample_problem(rng, **options) -> (model,
  true_start_state)``; see :mod:`selflearn.plan.model`). A domain module registers itself with
  ``@DOMAINS.register("lightdark", description="...")`` on its Domain class. A user's domain is named
  ``module:Class`` (the class is instantiated without arguments).
* :data:`PLANNERS`: name -> a guide factory ``factory(domain, params, model_dir) -> guide`` (``params``
  is the :class:`~selflearn.plan.pomcpow.POMCPOWParams`, ``model_dir`` the ``--model`` folder or None).
  ``info`` keys, all optional:

  ``needs_model``   True for a learned planner: it needs ``--model DIR`` (default False)
  ``validate``      ``validate(name, model_dir)``: raises UserError for a missing, corrupt or mismatched
                    model, so the driver refuses it before any episode starts
  ``model_files``   ``model_files(name, model_dir) -> list of paths``: the files whose content *is* the
                    model; stored results are keyed by their hash (default: every file under model_dir)

  ``pomcpow`` (the random guide) registers in :mod:`selflearn.plan.guide`; the learned guides ``igp``,
  ``sf-pgp`` and ``pgp`` in :mod:`selflearn.pgp.guides`. A user's planner is named ``module:factory``;
  the factory may carry the same ``info`` as an attribute ``registry_info = {"needs_model": True, ...}``.

This layer names no package above it: the layer that uses the registries (``experiments``) asks them
to scan ``selflearn.envs`` and ``selflearn.pgp`` (``DOMAINS.discover("selflearn.envs")``), so a new
domain or guide file there is found without editing any list. A lookup of a name already registered
scans nothing, so planning with ``pomcpow`` never imports torch.
"""

from __future__ import annotations

from selflearn.registry import Registry, callable_with, class_with

DOMAINS: Registry = Registry("domain", contract=class_with("sample_problem"),
                             what="a class whose instances have sample_problem(rng) -> (model, start state)")
PLANNERS: Registry = Registry("planner", contract=callable_with("domain", "params", "model_dir"),
                              what="a factory(domain, params, model_dir) -> guide")

__all__ = ["DOMAINS", "PLANNERS"]
