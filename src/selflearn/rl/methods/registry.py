"""The method registry: ``dqn``, ``ddqn`` (discrete actions), ``ddpg`` (continuous actions), and any
method a module registers (or names as ``module:Name``).

A method is a class built as ``cls(input_dim, action_size, **params)`` (``action_size``: the number of
discrete actions, or the action dimension), with ``act(x)``, ``update(batch) -> |TD errors|``,
``state_dict()`` and ``load_state_dict(tensors, meta)``. Its entry's info says ``actions``
("discrete" or "continuous": what the run builder converts the env's actions to) and
``default_explore`` (the exploration a run gets when it names none).
"""

from __future__ import annotations

from typing import Any

from pydantic import Field, field_validator

from selflearn.core.registry import ComponentParams, Registry, class_with

METHODS: Registry[Any] = Registry(
    "method",  # discovers its package: rl/methods/__init__.py
    contract=class_with("act", "update", "state_dict", "load_state_dict"),
    what="a class built as cls(input_dim, action_size, **params) with act, update, state_dict and load_state_dict")


def parse_hidden(v: Any) -> Any:
    """``"64,64"`` or ``[64, 64]`` -> ``(64, 64)``; anything else is a one-line error."""
    if isinstance(v, str):
        try:
            v = tuple(int(x) for x in v.replace(" ", "").split(",") if x)
        except ValueError:
            raise ValueError("hidden must be comma-separated layer widths such as 64,64") from None
    if isinstance(v, (list, tuple)) and (not v or any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in v)):
        raise ValueError("hidden must be one or more positive layer widths such as 64,64")
    return v


class MethodParams(ComponentParams):
    """The paper's defaults (section 5.2): ReLU layers [64, 64], Adam lr 0.001, gamma 0.98, tau 0.001.
    ``backward``: the written-out chain rule (``manual``, fast) or torch's autograd (``autograd``)."""

    hidden: tuple[int, ...] = (64, 64)
    lr: float = Field(1e-3, gt=0)
    gamma: float = Field(0.98, ge=0, le=1)
    tau: float = Field(1e-3, gt=0, le=1)
    backward: str = "manual"

    @field_validator("hidden", mode="before")
    @classmethod
    def _parse_hidden(cls, v: Any) -> Any:
        return parse_hidden(v)

    @field_validator("backward")
    @classmethod
    def _check_backward(cls, v: str) -> str:
        if v not in ("manual", "autograd"):
            raise ValueError("backward must be manual (written-out chain rule) or autograd")
        return v


def method_actions(name: str) -> str:
    """"discrete" or "continuous": the action kind the method ``name`` acts in."""
    return str(METHODS.get(name).info.get("actions", "continuous"))


__all__ = ["METHODS", "MethodParams", "method_actions", "parse_hidden"]
