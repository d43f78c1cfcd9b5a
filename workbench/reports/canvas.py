"""Figures on their own Agg canvas: plotting never touches pyplot or the caller's backend.

``matplotlib.figure.Figure`` with a ``FigureCanvasAgg`` renders to PNG whatever backend the
session (a notebook, a GUI) has selected, and is not registered with pyplot, so nothing has
to be closed and no window opens.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from workbench.io import atomic_savefig

DPI = 130  # every PNG the workbench writes


def subplots(nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float], **kwargs: Any) -> tuple[Figure, Any]:
    """``pyplot.subplots`` without pyplot: a figure on its own Agg canvas and its axes.

    Example::

        >>> fig, ax = subplots(figsize=(4, 3))
        >>> type(fig.canvas).__name__
        'FigureCanvasAgg'
    """
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def save_figure(fig: Figure, path: Path) -> Path:
    """Lay ``fig`` out and write it as a PNG at :data:`DPI`, atomically (its folder made if needed).

    Example::

        >>> import tempfile
        >>> fig, ax = subplots(figsize=(2, 2))
        >>> save_figure(fig, Path(tempfile.mkdtemp()) / "a" / "f.png").name
        'f.png'
    """
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_savefig(fig, path, dpi=DPI)
    return path
