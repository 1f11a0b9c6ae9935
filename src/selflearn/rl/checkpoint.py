"""Checkpoints: safetensors for every array (weights, optimizer moments, replay memory) plus JSON for the
config and the counters / generator states. Nothing is ever pickled or unpickled.

A checkpoint folder holds::

    config.json          the RunConfig (``RunConfig.to_dict()``)
    state.json           trainer counters, metrics so far, exploration / env / memory generator states,
                         optimizer hyper-parameters
    weights.safetensors  the method's networks and optimizer moments
    memory.safetensors   the replay memory's storage and sampler arrays

All four files are written under temporary names first and renamed into place only when every one
of them is written (``selflearn.core.fileio.atomic_files``), so a failure, a full disk included, leaves the
last good checkpoint and no temporary file. The two safetensors files carry the id of the state.json
they belong to, so a folder mixed from two saves is refused as corrupt; state.json records the hash of
the config, so a checkpoint whose config.json was edited (to another method, say) is refused too.
"""

from __future__ import annotations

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

from selflearn.core.errors import UserError
from selflearn.core.fileio import AUTO_RUN, PART_A, PART_A_FILES, PGP_MODEL, PGP_MODELS, atomic_files, found, shown
from selflearn.core.keys import config_key
from selflearn.rl.config import RunConfig

FORMAT = 1
FILES = PART_A_FILES  # config.json, state.json, weights.safetensors, memory.safetensors


@dataclass
class RunCheckpoint:
    """A training run's checkpoint as ``load_checkpoint`` reads it: the config, state.json's counters and
    generator states, the method's tensors and the replay memory's arrays."""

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


def saved_checkpoint(directory: str | Path) -> str | None:
    """What a folder holds that a new save would replace, in words: "a checkpoint" (with its episode when
    state.json says it) if any checkpoint file is there, another selflearn output ("a PGP model (pgp)"),
    else None. ``core.fileio.check_output`` applies the rule "a saved run is never replaced" with it."""
    there = found(directory)
    return None if there is None else there.words


def checkpoint_id(directory: str | Path) -> str | None:
    """The id of the checkpoint in ``directory`` (from its state.json), None when there is none readable:
    two folders with the same id hold the same save (a copy of it)."""
    try:
        cid = json.loads((Path(directory) / "state.json").read_text()).get("checkpoint_id")
    except (OSError, ValueError, AttributeError):
        return None
    return cid if isinstance(cid, str) else None


def is_checkpoint(directory: str | Path) -> bool:
    """Whether ``directory`` holds a whole checkpoint (its four files, state.json with its id): what a run
    that failed may leave behind (``core.fileio.claim_output``'s ``keep_if``)."""
    directory = Path(directory)
    return all((directory / name).is_file() for name in FILES) and checkpoint_id(directory) is not None


def refuse_other_outputs(directory: str | Path, what: str = "agent folder") -> None:
    """A folder that holds another kind of selflearn output (a PGP model, a folder of them, an auto run's
    folder) where a Part A agent is wanted: one UserError saying what it is, not "corrupt checkpoint"."""
    there = found(directory)
    if there is None or there.kind is PART_A:
        return
    if there.kind is PGP_MODEL:
        method = there.words.removeprefix("a PGP model").strip(" ()")
        is_what = "is a PGP model, not a Part A agent" + (f" (a {method!r} guide)" if method else "")
        use = f"; use it with 'selflearn plan --planner {method or 'pgp'} --model {directory}'"
    elif there.kind is PGP_MODELS:
        is_what = f"holds {there.words}, not a Part A agent"
        use = f"; use them with 'selflearn plan --planner pgp --model {directory}'"
    else:
        is_what = f"is {there.kind.name}, not a Part A agent"
        use = f"; its trained agent is in {str(Path(directory) / 'final')!r}" if there.kind is AUTO_RUN else ""
    raise UserError(f"{what} {shown(directory)} {is_what}{use}, or pass a folder written by Agent.save or selflearn "
                    f"train/auto --save")


def read_config(directory: str | Path) -> RunConfig:
    """The RunConfig stored in a checkpoint folder (UserError when missing or malformed)."""
    # Alike in shape to RunConfig.from_toml (check the file, parse it, one line per failure), but a
    # checkpoint has its own messages and JSON, so the two stay separate.
    path = Path(directory) / "config.json"
    if not Path(directory).is_dir():
        raise UserError(f"checkpoint folder {str(directory)!r} does not exist; pass a folder written by --save")
    refuse_other_outputs(directory, "checkpoint folder")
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


def load_checkpoint(directory: str | Path) -> RunCheckpoint:
    directory = Path(directory)
    config = read_config(directory)
    for name in FILES:
        if not (directory / name).is_file():
            raise UserError(f"no checkpoint in {str(directory)!r}: {name} is missing; pass a folder written by --save")
    try:
        state = json.loads((directory / "state.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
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
    return RunCheckpoint(config, state, weights, memory)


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


def check_arrays(directory: str | Path, weights: dict[str, torch.Tensor], memory: dict[str, np.ndarray],
                 weights_like: dict[str, torch.Tensor], memory_like: dict[str, np.ndarray],
                 env_steps: int | None = None) -> None:
    """Refuse, before anything is loaded, a checkpoint whose arrays are not exactly what the run's config
    builds: ``weights_like`` / ``memory_like`` are the freshly built method's and memory's own state dicts.
    Every array must have their names, shapes and dtypes; the weights and optimizer moments must be finite,
    and so must the stored transitions; the replay counters must agree with the capacity, with each other
    and with ``env_steps`` (one stored transition per env step). A UserError naming the file and array."""
    def bad(what: str) -> UserError:
        return UserError(f"corrupt checkpoint {str(directory)!r}: {what}; restore the folder from a good copy")

    for file, loaded, like in (("weights.safetensors", weights, weights_like), ("memory.safetensors", memory, memory_like)):
        missing = [k for k in like if k not in loaded]
        if missing:
            raise bad(f"{file} lacks {missing[0]}" + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
                      + ", which the run's config needs")
        extra = [k for k in loaded if k not in like]
        if extra:
            raise bad(f"{file} holds {extra[0]}" + (f" (and {len(extra) - 1} more)" if len(extra) > 1 else "")
                      + ", which the run's config does not build")
        for key, want in like.items():
            got = loaded[key]
            if tuple(got.shape) != tuple(want.shape):
                raise bad(f"{file}'s {key} has shape {tuple(got.shape)}, the run's config needs {tuple(want.shape)}")
            if got.dtype != want.dtype:
                raise bad(f"{file}'s {key} has dtype {_dtype_name(got.dtype)}, the run's config needs "
                          f"{_dtype_name(want.dtype)}")
    for key, value in weights.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise bad(f"weights.safetensors's {key} holds non-finite values (NaN or infinity)")
    for key, value in memory.items():
        if key.startswith("storage.field.") and value.dtype.kind == "f" and not bool(np.isfinite(value).all()):
            raise bad(f"memory.safetensors's {key} holds non-finite values (NaN or infinity)")
    _check_storage(bad, memory, env_steps)
    _check_sampler(bad, memory, memory_like)


def _dtype_name(dtype: Any) -> str:
    return str(dtype).removeprefix("torch.")


def _check_storage(bad: Any, memory: dict[str, np.ndarray], env_steps: int | None) -> None:
    """The ring buffer's counters and slot bookkeeping (``memory.base.Storage``): ``counters`` =
    (total_added, current_episode_start), 0 <= start <= total_added (= env_steps when the run counts them);
    slot i holds the newest absolute counter a < total_added with a % capacity == i (-1 if none yet)."""
    if "storage.counters" not in memory or "storage.absolute" not in memory:
        return
    total, start = (int(x) for x in memory["storage.counters"])
    capacity = memory["storage.absolute"].shape[0]
    if total < 0 or not 0 <= start <= total:
        raise bad(f"memory.safetensors's storage.counters are ({total}, {start}): the transitions stored and the "
                  f"start of the running episode must satisfy 0 <= start <= stored")
    if env_steps is not None and total != env_steps:
        raise bad(f"memory.safetensors's storage.counters say {total} transitions were stored, but state.json counts "
                  f"{env_steps} env steps (one transition each)")
    slots = np.arange(capacity, dtype=np.int64)
    newest = total - 1 - ((total - 1 - slots) % capacity)  # the newest a < total with a % capacity == slot
    expected = np.where(slots < total, newest, -1)
    absolute = memory["storage.absolute"]
    if not np.array_equal(absolute, expected):
        i = int(np.flatnonzero(absolute != expected)[0])
        raise bad(f"memory.safetensors's storage.absolute has {int(absolute[i])} at slot {i}, but {total} stored "
                  f"transitions in a capacity of {capacity} put {int(expected[i])} there")
    filled = expected >= 0
    for key, low, high in (("episode_start", 0, expected), ("episode_end", expected + 1, total)):
        name = f"storage.{key}"
        if name not in memory:
            continue
        value = memory[name]
        wrong = filled & ~((value >= low) & (value <= high))
        if key == "episode_end":
            wrong &= value != -1
        if wrong.any():
            i = int(np.flatnonzero(wrong)[0])
            raise bad(f"memory.safetensors's {name} has {int(value[i])} at slot {i}, outside the transitions stored "
                      f"(0..{total})")


def _check_sampler(bad: Any, memory: dict[str, np.ndarray], memory_like: dict[str, np.ndarray]) -> None:
    """A prioritized sampler's counters (``memory.prioritized``): its clock counts the stored transitions,
    the rank heap holds each stored transition once and sorts as often as the config says."""
    if "storage.counters" not in memory or "storage.absolute" not in memory:
        return
    total = int(memory["storage.counters"][0])
    stored = min(total, memory["storage.absolute"].shape[0])
    if "sampler.scalars" in memory:
        max_priority, steps = (float(x) for x in memory["sampler.scalars"][:2])
        if steps != total:
            raise bad(f"memory.safetensors's sampler.scalars count {steps:g} stored transitions, storage.counters "
                      f"{total}")
        if not (np.isfinite(memory["sampler.scalars"]).all() and max_priority > 0):
            raise bad(f"memory.safetensors's sampler.scalars hold a maximum priority of {max_priority:g}, not a "
                      f"finite number > 0")
    if "sampler.counters" in memory and "sampler.counters" in memory_like:
        size, since_sort, sort_every = (int(x) for x in memory["sampler.counters"])
        want_every = int(memory_like["sampler.counters"][2])
        if size != stored or sort_every != want_every or not 0 <= since_sort <= sort_every:
            raise bad(f"memory.safetensors's sampler.counters are ({size}, {since_sort}, {sort_every}); with {stored} "
                      f"stored transitions the run's config needs ({stored}, 0..{want_every}, {want_every})")
