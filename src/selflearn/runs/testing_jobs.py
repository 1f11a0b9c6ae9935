"""Tiny pure-Python jobs for testing and benchmarking the executors and the grid runner.

They live in the package (not under ``tests/``) so that spawned worker processes and Ray workers can
import them by name. Nothing here is used by the product itself.

* ``square``: ``{"x": 3} -> {"y": 9}``; raises ``ValueError`` when ``config["fail"]`` is true.
* ``logged_sleep``: sleeps ``config["sleep"]`` seconds, appends ``config["x"]`` to the file named by
  ``config["log"]`` (one line per execution, so a test can count how often each cell really ran).
* ``die_once``: the first call (per ``config["marker"]`` file) kills its own process, as an out-of-memory
  kill would; later calls return normally.
* ``die_always``: kills its own process whenever ``config["die"]`` is true.
* ``busy``: burns CPU for about ``config["work"]`` million loop iterations (for scaling benchmarks).
"""

from __future__ import annotations

import os
import time
from typing import Any


def square(config: dict[str, Any]) -> dict[str, Any]:
    if config.get("fail"):
        raise ValueError(f"cell x={config['x']} was asked to fail")
    return {"y": config["x"] ** 2, "pid": os.getpid()}


def logged_sleep(config: dict[str, Any]) -> dict[str, Any]:
    with open(config["log"], "a") as f:
        f.write(f"start {config['x']}\n")
    time.sleep(float(config.get("sleep", 0.0)))
    with open(config["log"], "a") as f:
        f.write(f"end {config['x']}\n")
    return {"y": config["x"] ** 2}


def busy(config: dict[str, Any]) -> dict[str, Any]:
    n = int(config.get("work", 1.0) * 1_000_000)
    acc = 0
    for i in range(n):
        acc = (acc + i * i) % 1_000_003
    return {"acc": acc, "pid": os.getpid()}


def die_once(config: dict[str, Any]) -> dict[str, Any]:
    marker = config.get("marker")
    if marker and config.get("die") and not os.path.exists(marker):
        with open(marker, "w") as f:
            f.write("died\n")
        os._exit(1)
    time.sleep(float(config.get("sleep", 0.0)))
    return {"y": config["x"] ** 2}


def die_always(config: dict[str, Any]) -> dict[str, Any]:
    if config.get("die"):
        os._exit(1)
    return {"y": config["x"] ** 2}
