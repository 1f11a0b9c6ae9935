"""The exploration registry: ``eg``, ``egc``, ``ou``, ``oua`` and any exploration a module registers.

An exploration is built as ``obj(action_size, rng, **params)`` and is an ``Exploration``
(``select(act, x, t)``, ``reset()``, ``level(t)``, ``state()``, ``load_state(state)``). Its entry's info
``actions`` lists the action kinds it is valid for (``("discrete",)`` for EG, ``("continuous",)`` for
the rest): the method's own kind (``selflearn.rl.methods.METHODS`` info) must be among them.
"""

from __future__ import annotations

from typing import Any

from selflearn.core.registry import Registry, class_with

EXPLORATIONS: Registry[Any] = Registry(
    "exploration",  # discovers its package: rl/explore/__init__.py
    contract=class_with("select", "reset", "level", "state", "load_state"),
    what="a class built as obj(action_size, rng, **params) with select, reset, level, state and load_state")


def valid_for(action_kind: str) -> list[str]:
    """The explorations valid for a method acting in ``action_kind`` ("discrete" or "continuous")."""
    return [e.name for e in EXPLORATIONS.entries() if action_kind in e.info.get("actions", ())]


__all__ = ["EXPLORATIONS", "valid_for"]
