"""The key of a config: the hash of its canonical JSON.

One function, ``config_key``, names a config wherever one must be recognised again: the results store
keys its rows by it (``selflearn.runs.store``) and a checkpoint records it beside the weights
(``selflearn.rl.checkpoint``), so a config edited after the save is refused.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any


def config_key(config: dict[str, Any]) -> str:
    """The store key / checkpoint key of a config: the first 32 hex digits of the SHA-256 of its canonical
    JSON (sorted keys, no white space, values JSON cannot write as their ``str``), so key order does not
    matter and every value does."""
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:32]


__all__ = ["config_key"]
