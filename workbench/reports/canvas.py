"""Figures on their own Agg canvas: plotting never touches pyplot or the caller's backend.

``matplotlib.figure.Figure`` with a ``FigureCanvasAgg`` renders to PNG whatever backend the
session (a notebook, a GUI) has selected, and is not registered with pyplot, so nothing has
to be closed and no window opens.
"""

from __future__ import annotations

from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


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
