"""Figures written to files: matplotlib on its Agg backend, each laid out, saved and closed."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save(fig: Any, path: str | Path, *, layout: bool = True, **savefig: Any) -> Path:
    """Write ``fig`` to ``path`` (laid out tight first if ``layout``; ``savefig`` as
    matplotlib's: dpi, bbox_inches, ...) and close it. Returns the path."""
    import matplotlib.pyplot as plt

    if layout:
        fig.tight_layout()
    fig.savefig(path, **savefig)
    plt.close(fig)
    return Path(path)
