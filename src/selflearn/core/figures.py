"""One place that makes and saves report figures (matplotlib, no display needed).

``fig, axes = new_figure(1, 2, size=(10, 4))`` ... ``save_figure(fig, path)`` lays the figure out,
writes a PNG atomically (a temporary file beside it, then a rename, so a crash or a full disk never
leaves a half-written figure), creates the folder and closes the figure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

DPI = 120


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def new_figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (6.4, 4.8), **kwargs: Any):
    """``plt.subplots`` on the Agg backend."""
    return pyplot().subplots(rows, cols, figsize=size, **kwargs)


def save_figure(fig: Any, path: str | Path, dpi: int = DPI) -> Path:
    """Lay out, write as PNG (atomically, creating the folder) and close a figure; returns its path."""
    from selflearn.core.fileio import atomic_path

    path = Path(path)
    try:
        fig.tight_layout()
    except Exception:  # noqa: BLE001 - layout is cosmetic; a figure that cannot be laid out is still saved
        pass
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    pyplot().close(fig)
    return path


__all__ = ["DPI", "new_figure", "pyplot", "save_figure"]
