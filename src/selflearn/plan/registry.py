"""The registries of Part B's components: planning domains and planners (guides).

* :data:`DOMAINS`: name -> a Domain class (``name``, ``sample_problem(rng, **options) -> (model,
  true_start_state)``; see :mod:`selflearn.plan.model`). A domain module registers itself with
  ``@DOMAINS.register("lightdark", description="...")`` on its Domain class. A user's domain is named
  ``module:Class`` (the class is instantiated without arguments).
* :data:`PLANNERS`: name -> a guide factory ``factory(domain, params, model_dir) -> guide`` (``params``
  is the :class:`~selflearn.plan.pomcpow.POMCPOWParams`, ``model_dir`` the ``--model`` folder or None).
  What it returns must be a guide (``selflearn.plan.contract.check_guide``: an instance with
  ``propose_action`` and ``value``); None or anything else is refused, never run as unguided POMCPOW.
  ``info`` keys, all optional:

  ``needs_model``   True for a learned planner: it needs ``--model DIR`` (default False)
  ``validate``      ``validate(name, model_dir)``: raises UserError for a missing, corrupt or mismatched
                    model, so the driver refuses it before any episode starts
  ``model_identity`` ``model_identity(name, model_dir) -> bytes``: what the model *is* (its settings and
                    weights, not the run that made it); stored results are keyed by its hash
  ``model_files``   ``model_files(name, model_dir) -> list of paths``: the files whose content is the
                    model, hashed when there is no ``model_identity`` (default: every file under model_dir);
                    with one, results a store holds under the files' hash (its earlier key) are adopted

  ``pomcpow`` (the random guide) registers in :mod:`selflearn.plan.guide`; the learned guides ``igp``,
  ``sf-pgp`` and ``pgp`` in :mod:`selflearn.pgp.guides`. A user's planner is named ``module:factory``;
  the factory may carry the same ``info`` as an attribute ``registry_info = {"needs_model": True, ...}``.

This layer names no package above it: the package root (``selflearn/__init__.py``) asks the registries
to scan ``selflearn.envs`` and ``selflearn.pgp`` (``DOMAINS.discover("selflearn.envs")``), so a new
domain or guide file there is found without editing any list. A lookup of a name already registered
scans nothing, so planning with ``pomcpow`` never imports torch.
"""

from __future__ import annotations

from typing import Any

from selflearn.core.errors import UserError
from selflearn.core.registry import Entry, Registry, callable_with, class_with


class PlanRegistry(Registry):
    """A :class:`~selflearn.core.registry.Registry` whose lookup errors never end in an empty list of choices:
    when nothing is registered (no package was scanned and no module registered itself), the error says
    how to make the name known instead (``hint``)."""

    def __init__(self, kind: str, *, hint: str, **kwargs: Any):
        super().__init__(kind, **kwargs)
        self.hint = hint

    def get(self, name: str) -> Entry:
        if not isinstance(name, str) or not name:
            names = self.names()
            raise UserError(f"a {self.kind} name must be a non-empty string (a registered name or module:Name), "
                            f"got {name!r}" + (f"; choose one of: {', '.join(sorted(names))}" if names else ""))
        if ":" not in name and name not in self._entries:   # a registered name still scans nothing
            self._scan()
            if not self._entries:
                raise UserError(f"unknown {self.kind} {name!r}: no {self.kind} is registered in this process; "
                                f"{self.hint}")
        return super().get(name)


DOMAINS: PlanRegistry = PlanRegistry(
    "domain", contract=class_with("sample_problem"),
    what="a class whose instances have sample_problem(rng) -> (model, start state)",
    hint="import the module that registers it (@DOMAINS.register), let DOMAINS scan its package "
         "(DOMAINS.discover(package)), or name a class as module:Class (e.g. mydomains:LineDomain)")
PLANNERS: PlanRegistry = PlanRegistry(
    "planner", contract=callable_with("domain", "params", "model_dir"),
    what="a factory(domain, params, model_dir) -> guide",
    hint="import the module that registers it (@PLANNERS.register), let PLANNERS scan its package "
         "(PLANNERS.discover(package)), or name a factory as module:factory (e.g. mydomains:greedy_factory)")

__all__ = ["DOMAINS", "PLANNERS", "PlanRegistry"]
