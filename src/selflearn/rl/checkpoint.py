"""Checkpoints: safetensors for every array (weights, optimizer moments, replay memory) plus JSON for the
config and the counters / generator states. Nothing is ever pickled or unpickled.

A checkpoint folder holds::

    config.json          the RunConfig (``RunConfig.to_dict()``)
    state.json           trainer counters, metrics so far, exploration / env / memory generator states,
                         optimizer hyper-parameters
    weights.safetensors  the method's networks and optimizer moments
    memory.safetensors   the replay memory's storage and sampler arrays

All four files are written under temporary names first and renamed into place only when every one
of them is written (``selflearn.fileio.atomic_files``), so a failure, a full disk included, leaves the
last good checkpoint and no temporary file. The two safetensors files carry the id of the state.json
they belong to, so a folder mixed from two saves is refused as corrupt; state.json records the hash of
the config, so a checkpoint whose config.json was edited (to another method, say) is refused too.
"""

from __future__ import annotations

import hashlib
import json
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.numpy import load_file as load_numpy
from safetensors.numpy import save_file as save_numpy
from safetensors.torch import load_file as load_torch
from safetensors.torch import save_file as save_torch

from selflearn.errors import UserError
from selflearn.fileio import atomic_files
from selflearn.rl.config import RunConfig

FORMAT = 1
FILES = ("config.json", "state.json", "weights.safetensors", "memory.safetensors")


def config_key(config: dict[str, Any]) -> str:
    """The hash of a config recorded with the weights: SHA-256 of its canonical JSON (as the results store's keys)."""
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:32]


@dataclass
class Checkpoint:
    config: RunConfig
    state: dict[str, Any]
    weights: dict[str, torch.Tensor]
    memory: dict[str, np.ndarray]


def save_checkpoint(directory: str | Path, config: RunConfig, state: dict[str, Any], weights: dict[str, torch.Tensor],
                    memory: dict[str, np.ndarray]) -> Path:
    directory = Path(directory)
    cid = uuid.uuid4().hex
    meta = {"checkpoint_id": cid, "format": str(FORMAT)}
    order = ("weights.safetensors", "memory.safetensors", "config.json", "state.json")  # state.json last
    try:
        with atomic_files(directory, order) as tmp:  # all written, then renamed; on a failure none is left
            tmp["config.json"].write_text(json.dumps(config.to_dict(), indent=2, sort_keys=True))
            tmp["state.json"].write_text(json.dumps({"format": FORMAT, "checkpoint_id": cid,
                                                     "config_key": config_key(config.to_dict()), **state}))
            save_torch({k: v.contiguous() for k, v in weights.items()}, str(tmp["weights.safetensors"]), metadata=meta)
            save_numpy({k: np.ascontiguousarray(v) for k, v in memory.items()}, str(tmp["memory.safetensors"]),
                       metadata=meta)
    except SafetensorError as exc:  # safetensors reports a full disk as its own error
        if "28" in str(exc) or "StorageFull" in str(exc) or "No space" in str(exc):
            raise UserError(f"no space left on the device while writing {str(directory)!r}; "
                            f"its last good version is kept") from None
        raise
    return directory


def read_config(directory: str | Path) -> RunConfig:
    """The RunConfig stored in a checkpoint folder (UserError when missing or malformed)."""
    # Alike in shape to RunConfig.from_toml (check the file, parse it, one line per failure), but a
    # checkpoint has its own messages and JSON, so the two stay separate.
    path = Path(directory) / "config.json"
    if not Path(directory).is_dir():
        raise UserError(f"checkpoint folder {str(directory)!r} does not exist; pass a folder written by --save")
    if not path.is_file():
        raise UserError(f"no checkpoint in {str(directory)!r}: config.json is missing; pass a folder written by --save")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        why = exc.msg if isinstance(exc, json.JSONDecodeError) else "not UTF-8 text"  # UnicodeDecodeError has no .msg
        raise UserError(f"corrupt checkpoint {str(directory)!r}: config.json is not valid JSON ({why})") from None
    try:
        return RunConfig.from_dict(data)
    except UserError as exc:
        raise UserError(f"corrupt checkpoint {str(directory)!r}: {exc}") from None


def load_checkpoint(directory: str | Path) -> Checkpoint:
    directory = Path(directory)
    config = read_config(directory)
    for name in FILES:
        if not (directory / name).is_file():
            raise UserError(f"no checkpoint in {str(directory)!r}: {name} is missing; pass a folder written by --save")
    try:
        state = json.loads((directory / "state.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"corrupt checkpoint {str(directory)!r}: state.json is not valid JSON") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise UserError(f"corrupt checkpoint {str(directory)!r}: state.json has no format {FORMAT} header")
    _check_counters(directory, state)
    recorded = state.get("config_key")
    if recorded is not None and recorded != config_key(config.to_dict()):
        raise UserError(f"checkpoint {str(directory)!r}: config.json was changed after the save (it does not match the "
                        f"config recorded with the weights); restore it, or start a new run with --save")
    try:
        from safetensors import safe_open

        for name in ("weights.safetensors", "memory.safetensors"):
            with safe_open(str(directory / name), framework="numpy") as f:
                if (f.metadata() or {}).get("checkpoint_id") != state.get("checkpoint_id"):
                    raise UserError(f"corrupt checkpoint {str(directory)!r}: {name} belongs to another save")
        weights = load_torch(str(directory / "weights.safetensors"))
        memory = load_numpy(str(directory / "memory.safetensors"))
    except (SafetensorError, OSError, ValueError) as exc:
        if isinstance(exc, UserError):
            raise
        raise UserError(f"corrupt checkpoint {str(directory)!r}: {str(exc).splitlines()[0]}") from None
    return Checkpoint(config, state, weights, memory)


def _check_counters(directory: Path, state: dict[str, Any]) -> None:
    """Refuse a state.json whose counters are not whole numbers >= 0 or contradict each other or its metrics
    (every episode takes at least one env step; one metrics row per episode, the last at the env step count)."""
    def bad(what: str) -> UserError:
        return UserError(f"corrupt checkpoint {str(directory)!r}: state.json {what}; restore the folder from a good "
                         f"copy, or start a new run with --save")

    def shown(value: Any) -> str:
        text = json.dumps(value)
        return text if len(text) <= 40 else text[:40] + "..."

    for key in ("episode", "env_steps", "updates", "seconds"):
        if key not in state:
            raise bad(f"lacks its {key} counter")
    for key in ("episode", "env_steps", "updates"):
        value = state[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise bad(f"has {key} {shown(value)}, not a whole number >= 0")
    seconds = state["seconds"]
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not 0 <= seconds <= sys.float_info.max:
        raise bad(f"has seconds {shown(seconds)}, not a finite number >= 0")
    metrics, episode, env_steps = state.get("metrics"), state["episode"], state["env_steps"]
    if not isinstance(metrics, list) or not isinstance(state.get("eval_curve"), list):
        raise bad("lacks its lists of episode metrics and greedy evaluations")
    if env_steps < episode:
        raise bad(f"counters contradict each other: {env_steps} env steps for {episode} episodes (each takes one "
                  f"step at least)")
    if len(metrics) != episode:
        raise bad(f"counters contradict each other: episode {episode} but {len(metrics)} rows of episode metrics")
    if episode == 0 and env_steps:
        raise bad(f"counters contradict each other: {env_steps} env steps before the first episode ended")
    last = metrics[-1] if metrics else None
    if last is not None and not isinstance(last, dict):
        raise bad(f"has a last metrics row {shown(last)}, not an object")
    if last is not None and (last.get("episode"), last.get("env_steps")) != (episode - 1, env_steps):
        raise bad(f"counters contradict each other: {episode} episodes done at {env_steps} env steps, but the last "
                  f"metrics row is episode {shown(last.get('episode'))} at {shown(last.get('env_steps'))} env steps "
                  f"(episodes count from 0)")
