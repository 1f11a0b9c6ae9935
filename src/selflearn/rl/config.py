"""``RunConfig``: one frozen, validated pydantic model that fully describes one training run.

A run *is* its config: ``config_key(config.to_dict())`` is its identity in the results store, and the
same config (seed included) gives the same numbers. Defaults are the paper's (ICAART 2020, section 5.2):
Adam lr = 0.001, gamma = 0.98, tau = 0.001, ReLU layers; alpha = 0.6 and beta annealed from 0.4 to 1 for
prioritized replay; HER "future" with k = 4; OU theta = 0.15, sigma = 0.3, mu = 0; 50 training episodes
(the bit-flip budget) unless ``episodes`` or ``steps`` says otherwise.

Bad input raises ``UserError`` with one line (unknown key, bad value, impossible combination).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from selflearn.errors import UserError, unknown
from selflearn.rl.explore import EXPLORATIONS, check_combination
from selflearn.rl.methods import METHODS

MEMORY_NAMES = ("expr", "prank", "pprop", "her", "hergd")
BASE_MEMORY_NAMES = ("expr", "prank", "pprop")
HINDSIGHT_NAMES = ("her", "hergd")
HER_STRATEGIES = ("future", "final", "episode", "random")
OUR_ENVS = ("bitflip", "pendulum")
DEFAULT_EPISODES = 50


def default_exploration(method: str, env: str) -> str:
    """eg for dqn/ddqn; for ddpg the paper uses EGC on bit-flip (5.1.1) and OU elsewhere."""
    if method == "ddpg":
        return "egc" if env == "bitflip" else "ou"
    return "eg"


class RunConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    # environment
    env: str = Field("bitflip", description="bitflip, pendulum, or any Gymnasium id (module:Id-v0 allowed)")
    reward: Literal["shaped", "non-shaped"] = "shaped"
    n_bits: int = Field(8, ge=1)
    target: Literal["table", "random"] = "table"
    max_episode_steps: int | None = Field(None, ge=1, description="None: 200 (bit-flip), 300 (pendulum), the env's own limit")
    end_on_success: bool = False
    # method
    method: str = "ddqn"
    hidden: tuple[int, ...] = (64, 64)
    lr: float = Field(1e-3, gt=0)
    gamma: float = Field(0.98, ge=0, le=1)
    tau: float = Field(1e-3, gt=0, le=1)
    batch_size: int = Field(64, ge=1)
    learning_starts: int = Field(200, ge=0, description="env steps before the first update")
    train_freq: int = Field(1, ge=1, description="update every train_freq env steps")
    gradient_steps: int = Field(1, ge=1, description="updates per training step")
    # memory
    memory: str = "expr"
    memory_base: str = "expr"
    capacity: int = Field(100_000, ge=1)
    alpha: float = Field(0.6, ge=0)
    beta0: float = Field(0.4, ge=0, le=1)
    her_strategy: str = "future"
    her_k: int = Field(4, ge=0)
    # exploration
    explore: str | None = None
    epsilon_start: float = Field(1.0, ge=0, le=1)
    epsilon_end: float = Field(0.05, ge=0, le=1)
    epsilon_decay_steps: int = Field(5000, ge=0)
    ou_theta: float = Field(0.15, ge=0)
    ou_sigma: float = Field(0.3, ge=0)
    ou_mu: float = 0.0
    ou_dt: float = Field(1.0, gt=0)
    oua_start: float = Field(1.0, ge=0)
    oua_end: float = Field(0.0, ge=0)
    oua_decay_steps: int = Field(10_000, ge=0)
    # budget and evaluation
    episodes: int | None = Field(None, ge=1)
    steps: int | None = Field(None, ge=1)
    eval_every: int = Field(0, ge=0, description="greedy evaluation every N episodes (0: only at the end)")
    eval_episodes: int = Field(10, ge=1)
    eval_max_steps: int | None = Field(None, ge=1, description="None: n flips (bit-flip), else the episode limit")
    seed: int = 0

    def __init__(self, **data: Any):
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise UserError(describe_validation_error(exc)) from None

    @model_validator(mode="before")
    @classmethod
    def _fill_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        if data.get("explore") is None:
            data["explore"] = default_exploration(data.get("method", "ddqn"), data.get("env", "bitflip"))
        if data.get("episodes") is None and data.get("steps") is None:
            data["episodes"] = DEFAULT_EPISODES
        return data

    @field_validator("hidden", mode="before")
    @classmethod
    def _parse_hidden(cls, v: Any) -> Any:
        if isinstance(v, str):
            try:
                v = tuple(int(x) for x in v.replace(" ", "").split(",") if x)
            except ValueError:
                raise ValueError(f"hidden must be comma-separated layer widths such as 64,64") from None
        if isinstance(v, (list, tuple)) and (not v or any(not isinstance(x, int) or x < 1 for x in v)):
            raise ValueError(f"hidden must be one or more positive layer widths such as 64,64")
        return v

    @model_validator(mode="after")
    def _check(self) -> "RunConfig":
        if not self.env:
            raise UserError("env must be bitflip, pendulum or a Gymnasium id such as CartPole-v1")
        if self.method not in METHODS:
            raise unknown("method", self.method, METHODS)
        if self.memory not in MEMORY_NAMES:
            raise unknown("memory", self.memory, MEMORY_NAMES)
        if self.memory_base not in BASE_MEMORY_NAMES:
            raise unknown("memory base", self.memory_base, BASE_MEMORY_NAMES)
        if self.her_strategy not in HER_STRATEGIES:
            raise unknown("HER strategy", self.her_strategy, HER_STRATEGIES)
        assert self.explore is not None
        if self.explore not in EXPLORATIONS:
            raise unknown("exploration", self.explore, EXPLORATIONS)
        check_combination(self.method, self.explore)
        if self.episodes is not None and self.steps is not None:
            raise UserError("give either episodes or steps, not both")
        return self

    # -- helpers ---------------------------------------------------------------------------------------
    @property
    def env_kind(self) -> str:
        return self.env if self.env in OUR_ENVS else "gym"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (the run's identity for ``config_key``)."""
        return self.model_dump(mode="json")

    def replace(self, **changes: Any) -> "RunConfig":
        """A validated copy with some fields changed."""
        return RunConfig(**{**self.to_dict(), **changes})

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RunConfig":
        if not isinstance(data, dict):
            raise UserError(f"a run config must be a table of keys, got {type(data).__name__}")
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path) -> "RunConfig":
        """Read a flat TOML file of RunConfig keys (a single ``[run]`` table is accepted too)."""
        path = Path(path)
        if not path.is_file():
            raise UserError(f"config file {str(path)!r} does not exist; pass a TOML file of run keys such as method = \"ddqn\"")
        try:
            data = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise UserError(f"malformed config file {str(path)!r}: {str(exc).splitlines()[0]}") from None
        if set(data) == {"run"} and isinstance(data["run"], dict):
            data = data["run"]
        return cls.from_dict(data)


def describe_validation_error(exc: ValidationError) -> str:
    """One line for the first problem of a pydantic ValidationError."""
    err = exc.errors()[0]
    loc = ".".join(str(x) for x in err.get("loc", ()) if not isinstance(x, int))
    msg = str(err.get("msg", "invalid value"))
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if err.get("type") == "extra_forbidden":
        return f"unknown config key {loc!r}; valid keys: {', '.join(RunConfig.model_fields)}"
    if not loc:
        return msg
    return f"bad value for {loc}: {msg} (got {err.get('input')!r})"
