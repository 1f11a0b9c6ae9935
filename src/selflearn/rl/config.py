"""``RunConfig``: one frozen, validated pydantic model that fully describes one training run.

A run *is* its config: ``config_key(config.to_dict())`` is its identity in the results store, and the
same config (seed included) gives the same numbers. The config holds each component as ``{name,
params}``: ``config.env``, ``config.method``, ``config.memory`` (with ``config.memory.base`` under a
relabelling transform such as HER) and ``config.explore``, each params a validated model from the
component's registry entry; the trainer's own settings (batch size, budget, evaluation, seed) sit
beside them. Defaults are the paper's (ICAART 2020, section 5.2), declared by each component.

The flat keys users know keep working, in Python, TOML and on the command line::

    RunConfig(method="ddqn", memory="hergd", memory_base="pprop", alpha=0.6, ou_sigma=0.3, n_bits=12)

A flat key goes to the chosen component whose parameters declare it (``alpha`` to the base sampler,
``n_bits`` to the ``bitflip`` env, ``ou_sigma`` to ``ou``/``oua``); a key that only components *not*
in this run declare (``ou_sigma`` with ``eg``) has no effect; a key no component declares
is a one-line error listing the valid ones. Reading works the same way (``config.n_bits``,
``config.memory_base``), and a component compares equal to its name (``config.memory == "her"``).
Nested dicts (what ``to_dict`` writes) are read back as they are.

Bad input raises ``UserError`` with one line (unknown key or name, bad value, impossible combination).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from collections.abc import Iterable
from typing import Any

from pydantic import (BaseModel, ConfigDict, Field, SerializeAsAny, ValidationError, ValidationInfo, field_validator,
                      model_validator)

from selflearn.envs.registry import ENVS
from selflearn.core.errors import UserError
from selflearn.core.fileio import check_input
from selflearn.core.registry import ComponentParams, Entry, NoParams, Registry, booleans_stay_booleans
from selflearn.rl.explore.registry import EXPLORATIONS
from selflearn.rl.memory.registry import MEMORIES
from selflearn.rl.methods.registry import METHODS
from selflearn.rl.rules import check_method_explore, memory_entries

DEFAULT_EPISODES = 50
#: the most steps of one greedy-evaluation episode when ``eval_max_steps`` is None and the env has no limit of
#: its own that ends it sooner: an env whose episodes never end cannot hang an evaluation
DEFAULT_EVAL_MAX_STEPS = 10_000
DEFAULTS = {"env": "bitflip", "method": "ddqn", "memory": "expr"}
KINDS = ("env", "method", "memory", "explore")
REGISTRIES: dict[str, Registry] = {"method": METHODS, "memory": MEMORIES, "explore": EXPLORATIONS, "env": ENVS}


class ComponentSpec(BaseModel):
    """One component of a run: its registered name (or ``module:Name``) and its validated parameters."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    params: SerializeAsAny[ComponentParams] = NoParams()

    def __eq__(self, other: object) -> bool:
        if isinstance(other, str):
            return self.name == other
        return isinstance(other, ComponentSpec) and self.model_dump() == other.model_dump()

    def __hash__(self) -> int:
        return hash(self.name)

    def __str__(self) -> str:
        return self.name


class MemorySpec(ComponentSpec):
    """A memory: a base sampler (``base`` None) or a relabelling transform over ``base``."""

    base: ComponentSpec | None = None


def default_exploration(method: str, env: str) -> str:
    """The method's ``default_explore`` unless the env alias names one for it: EG for DQN/DDQN; for DDPG
    the paper uses EGC on bit-flip (5.1.1) and OU elsewhere."""
    per_env = ENVS.get(env).info.get("default_explore", {}) if is_alias(env) else {}
    return per_env.get(method) or METHODS.get(method).info.get("default_explore") or EXPLORATIONS.names()[0]


def is_alias(env: str) -> bool:
    """Whether ``env`` is a registered alias (else it is a Gymnasium id)."""
    return isinstance(env, str) and ":" not in env and env in ENVS


class RunConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    # the components: {name, params}
    env: ComponentSpec = Field(description="bitflip, pendulum, or any Gymnasium id (module:Id-v0 allowed)")
    method: ComponentSpec
    memory: MemorySpec
    explore: ComponentSpec
    # the trainer's settings
    max_episode_steps: int | None = Field(None, ge=1, description="None: the env alias's (200 bit-flip, 300 pendulum) or the env's own limit")
    capacity: int = Field(100_000, ge=1, description="replay memory capacity")
    batch_size: int = Field(64, ge=1)
    learning_starts: int = Field(200, ge=0, description="env steps before the first update")
    train_freq: int = Field(1, ge=1, description="update every train_freq env steps")
    gradient_steps: int = Field(1, ge=1, description="updates per training step")
    # budget and evaluation
    episodes: int | None = Field(None, ge=1)
    steps: int | None = Field(None, ge=1)
    eval_every: int = Field(0, ge=0, description="greedy evaluation every N episodes (0: only at the end)")
    eval_episodes: int = Field(10, ge=1)
    eval_max_steps: int | None = Field(None, ge=1, description="steps per greedy-evaluation episode at most; None: n "
                                       "flips (bit-flip), else the episode limit, or "
                                       f"{DEFAULT_EVAL_MAX_STEPS} for an env with none (its episodes may never "
                                       "end)")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="every generator of the run is seeded from it")

    def __init__(self, **data: Any):
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise UserError(describe_validation_error(exc)) from None

    @field_validator("*", mode="before")
    @classmethod
    def _booleans_stay_booleans(cls, value: Any, info: ValidationInfo) -> Any:
        return booleans_stay_booleans(cls, value, info)

    @field_validator("steps", "episodes", "eval_episodes", "eval_max_steps", "max_episode_steps", mode="before")
    @classmethod
    def _whole_budgets(cls, value: Any, info: ValidationInfo) -> Any:
        """A float budget (``steps = 2e4`` in TOML) is taken when it is a whole number, exactly; a fraction,
        NaN, an infinity or one beyond any machine (``1e20``) is refused with the limit (``core.limits``)."""
        if isinstance(value, float):
            from selflearn.core.limits import parse_budget

            unit = "episodes" if "episodes" in str(info.field_name) and info.field_name != "max_episode_steps" else "env steps"
            return parse_budget(repr(value), str(info.field_name), unit=unit)
        return value

    @model_validator(mode="before")
    @classmethod
    def _components(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        return _normalise(dict(data))

    @model_validator(mode="after")
    def _check(self) -> "RunConfig":
        from selflearn.core.limits import MAX_ENV_STEPS, check_budget, limit_text

        check_method_explore(self.method.name, self.explore.name)
        if self.episodes is not None and self.steps is not None:
            raise UserError("give either episodes or steps, not both")
        # budgets of work beyond any machine are refused here, before anything is built (core.limits)
        if self.steps is not None:
            check_budget(self.steps, "steps")
        if self.episodes is not None:
            check_budget(self.episodes, "episodes", unit="episodes")
        check_budget(self.eval_episodes, "eval_episodes", unit="episodes")
        for key in ("eval_max_steps", "max_episode_steps"):
            if getattr(self, key) is not None:
                check_budget(getattr(self, key), key)
        per_episode = self.eval_max_steps or self.max_episode_steps or DEFAULT_EVAL_MAX_STEPS
        if self.eval_episodes * per_episode > MAX_ENV_STEPS:  # each greedy test may take this many env steps
            raise UserError(f"eval_episodes {self.eval_episodes} of up to {per_episode} steps plan "
                            f"{self.eval_episodes * per_episode} env steps per greedy evaluation, more than any "
                            f"machine can run: a run may take {limit_text()}; give fewer eval_episodes or a smaller "
                            f"eval_max_steps")
        return self

    # -- flat reading: config.n_bits, config.memory_base, config.ou_sigma ... -------------------------
    def __getattr__(self, name: str) -> Any:
        if not name.startswith("_"):
            flat = self.flat_params()
            if name in flat:
                return flat[name]
            if name == "memory_base":
                return self.memory.base.name if self.memory.base is not None else None
        return super().__getattr__(name)  # type: ignore[misc]

    def components(self) -> dict[str, ComponentSpec]:
        """kind -> spec, the memory's base as ``"memory_base"`` when there is one."""
        out: dict[str, ComponentSpec] = {k: getattr(self, k) for k in KINDS}
        if self.memory.base is not None:
            out["memory_base"] = self.memory.base
        return out

    def flat_params(self) -> dict[str, Any]:
        """Every chosen component's parameters under their flat keys."""
        flat: dict[str, Any] = {}
        for spec in self.components().values():
            names = type(spec.params).flat_names
            flat.update({names.get(f, f): v for f, v in spec.params.model_dump().items()})
        return flat

    # -- helpers ---------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able nested dict (the run's identity for ``config_key``)."""
        return self.model_dump(mode="json")

    def to_flat(self) -> dict[str, Any]:
        """The same run as flat keys (component names, every parameter under its flat key, the trainer's
        settings): what ``replace`` and the command line start from."""
        out: dict[str, Any] = {k: getattr(self, k).name for k in KINDS}
        if self.memory.base is not None:
            out["memory_base"] = self.memory.base.name
        out.update(self.flat_params())
        out.update({k: getattr(self, k) for k in type(self).model_fields if k not in KINDS})
        return out

    def replace(self, **changes: Any) -> "RunConfig":
        """A validated copy with some flat keys changed (parameters carry over to a new component of the
        same kind where it declares them, e.g. ``ou_sigma`` from ``ou`` to ``oua``)."""
        return RunConfig(**{**self.to_flat(), **changes})

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RunConfig":
        """From ``to_dict``'s nested form, from flat keys, or from a mix of the two."""
        if not isinstance(data, dict):
            raise UserError(f"a run config must be a table of keys, got {type(data).__name__}")
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path) -> "RunConfig":
        """Read a flat TOML file of RunConfig keys (a single ``[run]`` table is accepted too)."""
        path = check_input(path, "config file", 'pass a TOML file of run keys such as method = "ddqn"')
        try:
            data = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise UserError(f"malformed config file {str(path)!r}: {str(exc).splitlines()[0]}") from None
        if set(data) == {"run"} and isinstance(data["run"], dict):
            data = data["run"]
        return cls.from_dict(data)


TRAINER_KEYS = tuple(k for k in RunConfig.model_fields if k not in KINDS)


# ----------------------------------------------------------------------------------------------------------
# flat keys and nested dicts -> {name, params} specs
def _split(value: Any, kind: str) -> tuple[str | None, dict[str, Any], Any]:
    """A component value (a name, a nested dict, a spec or None) -> (name, explicit params, nested base)."""
    if isinstance(value, str) and not value.strip():   # an empty name is a mistake, not a request for the default
        registry = REGISTRIES["memory" if kind == "memory base" else kind]
        raise UserError(f"{kind} name is empty; choose one of: {', '.join(registry.names())} (or leave it out for the "
                        f"default)")
    if value is None or isinstance(value, str):
        return value, {}, None
    if isinstance(value, ComponentSpec):
        value = value.model_dump()
    if isinstance(value, dict) and isinstance(value.get("name"), str) and set(value) <= {"name", "params", "base"}:
        params = value.get("params") or {}
        if isinstance(params, BaseModel):
            params = params.model_dump()
        if not isinstance(params, dict):
            raise UserError(f"{kind} params must be a table of keys, got {type(params).__name__}")
        return value["name"], dict(params), value.get("base")
    registry = REGISTRIES["memory" if kind == "memory base" else kind]
    raise UserError(f"{kind} must be a name such as {registry.names()[0]!r} or a table with name and params, "
                    f"got {value!r}")


def _entries(names: dict[str, str | None]) -> dict[str, Entry | None]:
    """kind -> registry entry of the chosen components (None: an env that is a plain Gymnasium id, or no base)."""
    memory, base = memory_entries(names["memory"], names["memory_base"])
    # a base under a base memory would do nothing: refused, except the default "expr" and the memory's own
    # name, which flat configs (the grids', checkpoints' config.json) may carry for every memory: inert
    if base is None and names["memory_base"] not in (None, "expr", names["memory"]):
        from selflearn.rl.memory.registry import transform_names

        raise UserError(f"memory_base applies only to a memory that relabels over a base "
                        f"({', '.join(transform_names())}), not to memory {names['memory']!r}; drop memory_base, or "
                        f"use e.g. memory 'her' with memory_base {names['memory_base']!r}")
    entries: dict[str, Entry | None] = {
        "env": ENVS.get(names["env"]) if is_alias(names["env"]) else None,
        "method": METHODS.get(names["method"]),
        "memory": memory,
        "memory_base": base,
        "explore": EXPLORATIONS.get(names["explore"]),
    }
    if not names["env"]:
        raise UserError("env must be bitflip, pendulum or a Gymnasium id such as CartPole-v1")
    return entries


def check_keys_in_use(config: RunConfig, keys: Iterable[str], where: str) -> None:
    """Refuse a flat key the user wrote (``where``: ``--set`` or the config file) that only a component this
    run does not use takes (``ou_sigma`` with ``--explore eg``): programmatic configs may carry such keys for
    the components a grid varies, but a key a user wrote and that changes nothing is a mistake."""
    in_use: dict[str, str] = {}      # flat key -> the kind of the component in use that takes it
    for kind in KINDS:
        spec = getattr(config, kind)
        if kind != "env" or is_alias(spec.name):
            in_use.update({k: kind for k in REGISTRIES[kind].get(spec.name).params.flat_keys()})
    if config.memory.base is not None:
        in_use.update({k: "memory" for k in MEMORIES.get(config.memory.base.name).params.flat_keys()})
    for key in keys:
        if key in in_use or key in TRAINER_KEYS or key in KINDS or key == "memory_base":
            continue
        owners = [f"{kind} {e.name}" for kind, registry in REGISTRIES.items() for e in registry.entries()
                  if key in e.params.flat_keys()]
        if owners:
            used = ", ".join(f"{kind} {getattr(config, kind).name}" for kind in ("env", "method", "memory", "explore"))
            raise UserError(f"{where} {key} is a parameter of {' and '.join(owners)}, which this run does not use "
                            f"({used}); drop it, or choose that component")


def _all_flat_keys() -> set[str]:
    """Every flat key any registered component declares (a key only another component takes is inert)."""
    return {k for registry in REGISTRIES.values() for e in registry.entries() for k in e.params.flat_keys()}


def _route(flat: dict[str, Any], entries: dict[str, Entry | None]) -> dict[str, dict[str, Any]]:
    """Flat keys -> per-kind params (field names); ambiguous or unknown keys are one-line errors."""
    routed: dict[str, dict[str, Any]] = {kind: {} for kind in entries}
    for key, value in flat.items():
        takers = [kind for kind, e in entries.items() if e is not None and key in e.params.flat_keys()]
        if len(takers) > 1:
            raise UserError(f"config key {key!r} is ambiguous: it is a parameter of {' and '.join(takers)}; "
                            f"give it inside one of them, e.g. {takers[0]} = {{name = ..., params = {{...}}}}")
        if takers:
            entry = entries[takers[0]]
            routed[takers[0]][entry.params.flat_keys()[key]] = value
        elif key not in _all_flat_keys():
            valid = sorted(set(TRAINER_KEYS) | set(KINDS) | {"memory_base"} |
                           {k for e in entries.values() if e is not None for k in e.params.flat_keys()})
            raise UserError(f"unknown config key {key!r}; valid keys: {', '.join(valid)}")
    return routed


def _params(entry: Entry | None, kind: str, values: dict[str, Any]) -> ComponentParams:
    """The validated parameter model; errors name the flat key the user wrote."""
    if entry is None:
        if values:
            raise UserError(f"{kind} takes no parameters here, got {', '.join(values)}")
        return NoParams()
    try:
        return entry.params(**values)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = str(err["loc"][0]) if err.get("loc") else ""
        if err.get("type") == "extra_forbidden":
            raise UserError(f"unknown key {field!r} for {kind} {entry.name}; valid keys: "
                            f"{', '.join(entry.params.model_fields) or 'none'}") from None
        msg = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
        raise UserError(f"bad value for {entry.params.flat_names.get(field, field)}: {msg} "
                        f"(got {err.get('input')!r})") from None


def _normalise(data: dict[str, Any]) -> dict[str, Any]:
    """Flat keys and nested dicts -> the four component specs plus the trainer's settings."""
    names: dict[str, str | None] = {}
    explicit: dict[str, dict[str, Any]] = {}
    nested_base = None
    for kind in KINDS:
        names[kind], explicit[kind], base = _split(data.pop(kind, None), kind)
        nested_base = base if kind == "memory" else nested_base
    base_name, explicit["memory_base"], _ = _split(nested_base, "memory base")
    flat_base, _, _ = _split(data.pop("memory_base", None), "memory base")
    names["memory_base"] = flat_base if flat_base is not None else base_name
    for kind, default in DEFAULTS.items():
        names[kind] = names[kind] or default
    names["explore"] = names["explore"] or default_exploration(names["method"], names["env"])
    entries = _entries(names)
    flat = {k: data.pop(k) for k in list(data) if k not in TRAINER_KEYS}
    routed = _route(flat, entries)
    specs = {kind: {**explicit.get(kind, {}), **routed[kind]} for kind in entries}
    params = {kind: _params(entries[kind], kind, specs[kind]) for kind in entries}
    base = None
    if entries["memory_base"] is not None:
        base = ComponentSpec(name=names["memory_base"] or "expr", params=params["memory_base"])
    data.update(env=ComponentSpec(name=names["env"], params=params["env"]),
                method=ComponentSpec(name=names["method"], params=params["method"]),
                memory=MemorySpec(name=names["memory"], params=params["memory"], base=base),
                explore=ComponentSpec(name=names["explore"], params=params["explore"]))
    if data.get("episodes") is None and data.get("steps") is None:
        data["episodes"] = DEFAULT_EPISODES
    return data


def describe_validation_error(exc: ValidationError) -> str:
    """One line for the first problem of a pydantic ValidationError."""
    err = exc.errors()[0]
    loc = ".".join(str(x) for x in err.get("loc", ()) if not isinstance(x, int))
    msg = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
    if err.get("type") == "extra_forbidden":
        return f"unknown config key {loc!r}; valid keys: {', '.join(RunConfig.model_fields)}"
    if not loc:
        return msg
    return f"bad value for {loc}: {msg} (got {err.get('input')!r})"


__all__ = ["ComponentSpec", "DEFAULT_EPISODES", "DEFAULT_EVAL_MAX_STEPS", "MemorySpec", "RunConfig", "TRAINER_KEYS", "default_exploration",
           "is_alias"]
