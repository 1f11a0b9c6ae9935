"""Checkpoints of learned guides: ``model.safetensors`` (weights, no pickle) + ``config.json`` in one folder.

``config.json`` holds the format tag, the method (``pgp``, ``sf-pgp`` or ``igp``), the network shapes,
the training settings, the dataset's metadata and summary, the value calibration and the action box.
Loading checks all of it: a missing, corrupt or mismatched file (wrong format, unknown method, weights
that do not fit the shapes, a calibration or action box that is not finite numbers) is one ``UserError``
naming the file and what would fix it. ``config.json`` records the SHA-256 of the weights file saved with
it, so a folder mixed from two saves (another model's ``model.safetensors`` copied in) is refused too.

The same training on the same data gives the same ``model.safetensors``, byte for byte, and the same
:func:`model_identity`, which keys the model's stored evaluation results; ``config.json`` also records the
run that made the model (``RUN_RECORD``: where its data lay, how long collection and training took),
which is not part of that identity.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from selflearn.core.errors import UserError
from selflearn.core.fileio import atomic_files
from selflearn.pgp.networks import GuideModel, NetConfig

FORMAT = "selflearn.pgp.checkpoint/1"
METHODS = ("pgp", "sf-pgp", "igp")
WEIGHTS, CONFIG = "model.safetensors", "config.json"
# the fields of config.json that describe the run that made the model rather than the model: they differ
# between two runs that train the same weights from the same data (paths, wall-clock times)
RUN_RECORD = (("dataset", "path"), ("dataset", "collect_seconds"), ("extra", "seconds"), ("weights_sha256",))


@dataclass
class Checkpoint:
    method: str
    model: GuideModel
    train: dict[str, Any] = field(default_factory=dict)
    dataset: dict[str, Any] = field(default_factory=dict)
    calibration: dict[str, float] = field(default_factory=lambda: {"a": 1.0, "b": 0.0})
    action_low: list[float] = field(default_factory=list)
    action_high: list[float] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


def save_checkpoint(ck: Checkpoint, directory: str | Path) -> Path:
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in ck.model.state_dict().items()}
    config = dict(format=FORMAT, method=ck.method, net=ck.model.cfg.to_dict(), train=ck.train, dataset=ck.dataset,
                  calibration=ck.calibration, action_low=list(map(float, ck.action_low)),
                  action_high=list(map(float, ck.action_high)), extra=ck.extra)
    # both files under temporary names first, with the user's umask, renamed in this order: the weights
    # last: a folder whose weights match its config is a finished save (``is_complete``), so a stop between
    # the two renames leaves an unfinished one, never an old config beside new weights
    with atomic_files(directory, (CONFIG, WEIGHTS)) as tmp:
        # one metadata entry: safetensors writes a metadata table in an order that changes from process to
        # process, so two entries would make the same weights two different files
        save_file(state, str(tmp[WEIGHTS]), metadata={"checkpoint": json.dumps({"format": FORMAT, "method": ck.method})})
        config["weights_sha256"] = _sha256(tmp[WEIGHTS])  # ties the two files together: see load_checkpoint
        tmp[CONFIG].write_text(json.dumps(config, indent=2, default=str))
    return directory


def is_complete(directory: str | Path) -> bool:
    """Whether ``directory`` holds a finished save: both files, and the weights whose SHA-256 its config
    records (a config without the hash, from before it was recorded, counts as finished)."""
    directory = Path(directory)
    try:
        return (directory / WEIGHTS).is_file() and _weights_match(json.loads((directory / CONFIG).read_text()),
                                                                  directory / WEIGHTS)
    except (OSError, ValueError, AttributeError):
        return False


def discard(directory: str | Path) -> None:
    """Make ``directory`` no longer hold a finished save (its weights removed), before the files of a new
    save are written beside them: a stop before ``save_checkpoint`` ends then leaves an unfinished folder,
    never an earlier model beside the new one's files."""
    (Path(directory) / WEIGHTS).unlink(missing_ok=True)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _weights_match(config: dict[str, Any], weights: Path) -> bool:
    """Whether ``weights`` is the file saved with ``config`` (its recorded SHA-256). Checkpoints saved before
    the hash was recorded have no weights_sha256: accepted as they are, so that existing folders keep loading."""
    recorded = config.get("weights_sha256")
    return recorded is None or recorded == _sha256(weights)


def model_identity(directory: str | Path) -> bytes:
    """What the model in ``directory`` *is*, as bytes: its ``config.json`` without the ``RUN_RECORD``
    fields (canonical JSON) and every weight tensor (name, dtype, shape, values, in name order). Two runs
    that train the same weights with the same settings on the same data give the same bytes (the
    folder's name, the data file's path and the wall-clock times do not count); any other difference in
    the settings, the calibration or a single weight changes them. Read from the files as they are:
    call it on a folder ``load_checkpoint`` accepted."""
    from safetensors import safe_open

    directory = Path(directory)
    config = json.loads((directory / CONFIG).read_text())
    for path in RUN_RECORD:
        table = config
        for key in path[:-1]:
            table = table.get(key) if isinstance(table, dict) else None
        if isinstance(table, dict):
            table.pop(path[-1], None)
    h = hashlib.sha256()
    with safe_open(str(directory / WEIGHTS), "pt") as f:
        for name in sorted(f.keys()):
            t = f.get_tensor(name).contiguous()
            h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return json.dumps(config, sort_keys=True, default=str).encode() + b"\0" + h.digest()


def _is_finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_settings(config: dict[str, Any], act_dim: int, cfg_path: Path, fix: str) -> None:
    """The calibration, the action box and the tables of ``config``: one UserError naming what is wrong."""
    where = repr(str(cfg_path))
    for key in ("train", "dataset", "extra"):
        if not isinstance(config.get(key, {}), dict):
            raise UserError(f"{where} has {key} {json.dumps(config[key], default=str)}; expected a table of keys; {fix}")
    cal = config.get("calibration", {"a": 1.0, "b": 0.0})
    if not (isinstance(cal, dict) and _is_finite(cal.get("a")) and _is_finite(cal.get("b"))):
        raise UserError(f"{where} has calibration {json.dumps(cal, default=str)}; expected a table with finite numbers a and b, "
                        f"such as {{\"a\": 1.0, \"b\": 0.0}}; {fix}")
    for key in ("action_low", "action_high"):
        vals = config.get(key, [])  # []: the data recorded no action box
        if not (isinstance(vals, list) and len(vals) in (0, act_dim) and all(_is_finite(v) for v in vals)):
            raise UserError(f"{where} has {key} {json.dumps(vals, default=str)}; expected a list of {act_dim} finite numbers "
                            f"(the action dimension) or []; {fix}")
    low, high = config.get("action_low", []), config.get("action_high", [])
    if low and high and any(lo > hi for lo, hi in zip(low, high)):
        raise UserError(f"{where} has action_low {low} above action_high {high}; expected low <= high; {fix}")


def resolve_model_dir(directory: str | Path, method: str | None = None) -> Path:
    """``directory`` itself if it holds a checkpoint, else ``directory/<method>`` (a pipeline's models folder)."""
    directory = Path(directory)
    if (directory / CONFIG).exists() or method is None:
        return directory
    if (directory / method / CONFIG).exists():
        return directory / method
    return directory


def load_checkpoint(directory: str | Path, method: str | None = None) -> Checkpoint:
    """Load and check a checkpoint folder; ``method`` (if given) must match the stored one."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    directory = resolve_model_dir(directory, method)
    cfg_path, w_path = directory / CONFIG, directory / WEIGHTS
    fix = "retrain it with 'selflearn pgp train'"
    if not cfg_path.exists() or not w_path.exists():
        raise UserError(f"no checkpoint in {str(directory)!r} (need {CONFIG} and {WEIGHTS}); {fix}")
    try:
        config = json.loads(cfg_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{str(cfg_path)!r} is not valid JSON ({exc.__class__.__name__}); {fix}") from exc
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        got = config.get("format") if isinstance(config, dict) else type(config).__name__
        raise UserError(f"{str(cfg_path)!r} has checkpoint format {got!r}, expected {FORMAT!r}; {fix}")
    stored = config.get("method")
    if stored not in METHODS:
        raise UserError(f"{str(cfg_path)!r} names method {stored!r}; expected one of: {', '.join(METHODS)}")
    if method is not None and stored != method:
        raise UserError(f"checkpoint {str(directory)!r} is a {stored!r} model, not {method!r}; "
                        f"pass the folder of a {method!r} model")
    try:
        net_cfg = NetConfig(**config["net"])
        model = GuideModel(net_cfg)
    except (KeyError, TypeError, ValueError, AssertionError) as exc:
        raise UserError(f"{str(cfg_path)!r} has malformed network settings ({exc}); {fix}") from exc
    _check_settings(config, net_cfg.act_dim, cfg_path, fix)
    try:
        state = load_file(str(w_path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise UserError(f"{str(w_path)!r} is not a readable safetensors file ({exc.__class__.__name__}); {fix}") from exc
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "shape mismatch"
        raise UserError(f"{str(w_path)!r} does not match the shapes in {CONFIG} ({first}); {fix}") from exc
    if any(not bool(torch.isfinite(v).all()) for v in state.values() if v.is_floating_point()):
        raise UserError(f"{str(w_path)!r} holds non-finite weights; {fix}")
    if not _weights_match(config, w_path):
        raise UserError(f"corrupt checkpoint {str(directory)!r}: {WEIGHTS} belongs to another save or was changed "
                        f"(its SHA-256 is not the weights_sha256 recorded in {CONFIG}); copy a model folder whole, "
                        f"or {fix}")
    model.eval()
    return Checkpoint(method=stored, model=model, train=config.get("train", {}), dataset=config.get("dataset", {}),
                      calibration=config.get("calibration", {"a": 1.0, "b": 0.0}),
                      action_low=config.get("action_low", []), action_high=config.get("action_high", []),
                      extra=config.get("extra", {}))
