"""Per-episode training metrics as a CSV file beside the checkpoint (and TensorBoard when it is installed).

``MetricsLog(folder)`` writes ``folder/metrics.csv``: one row per finished episode with the columns of
:data:`COLUMNS` (the trainer's per-episode metrics). ``start(metrics)`` rewrites the file from the
metrics a run starts with (none, or those of the checkpoint it resumes), so that rows of episodes done
after the last checkpoint by a run that was killed do not stay; ``append(m)`` adds one row and flushes.
When the ``tensorboard`` package is importable, the same values also go to ``folder/tensorboard/``
(``tensorboard --logdir folder``); without it nothing else is written.
"""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path
from typing import Any

from selflearn.core.fileio import atomic_path

COLUMNS = ("episode", "return", "length", "env_steps", "success", "explore", "td_abs_mean", "seconds")
FILE = "metrics.csv"


def _row(m: dict[str, Any]) -> dict[str, Any]:
    return {k: ("" if m.get(k) is None else m.get(k)) for k in COLUMNS}


class MetricsLog:
    def __init__(self, folder: str | Path):
        self.path = Path(folder) / FILE
        self._file = None
        self._writer = None
        self._tb = None

    def start(self, metrics: list[dict[str, Any]]) -> None:
        with atomic_path(self.path) as tmp, tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(_row(m) for m in metrics)
        self._file = self.path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=COLUMNS)
        if importlib.util.find_spec("tensorboard") is not None:  # optional: only when installed
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.path.parent / "tensorboard"), purge_step=len(metrics))

    def append(self, m: dict[str, Any]) -> None:
        if self._writer is None:
            return
        self._writer.writerow(_row(m))
        self._file.flush()
        if self._tb is not None:
            for key in ("return", "length", "explore", "td_abs_mean"):
                if isinstance(m.get(key), (int, float)):
                    self._tb.add_scalar(f"train/{key}", m[key], m["episode"])

    def __enter__(self) -> "MetricsLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = self._writer = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None


__all__ = ["COLUMNS", "FILE", "MetricsLog"]
