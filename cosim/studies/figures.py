"""Figure helpers shared by the studies: distinct colours for many series, legends outside.

A figure with a dozen PWM frequencies or commands stays readable: every series gets its
own colour (evenly spaced on a perceptually uniform map, not the 10-colour cycle that
repeats), and the legend sits to the right of the axes, where it hides no data.
"""

from __future__ import annotations

from typing import Any

__all__ = ["series_colours", "legend_outside"]

#: Up to this many series use the qualitative ``tab10`` colours; more use ``viridis``.
QUALITATIVE_MAX = 10


def series_colours(n: int) -> list[tuple[float, float, float, float]]:
    """``n`` distinct RGBA colours, in series order."""
    import matplotlib

    if n <= QUALITATIVE_MAX:
        cmap = matplotlib.colormaps["tab10"]
        return [cmap(k) for k in range(n)]
    cmap = matplotlib.colormaps["viridis"]
    return [cmap(k / (n - 1) * 0.92) for k in range(n)]  # 0.92: skip the palest yellow


def legend_outside(ax: Any, **kw: Any) -> Any:
    """The axes' legend to the right of the axes (upper left corner at the axes' right edge).

    Saving with ``bbox_inches="tight"`` or `Figure.tight_layout` keeps it in the figure.
    Returns the legend (None when nothing is labelled).
    """
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return None
    options = {"loc": "upper left", "bbox_to_anchor": (1.02, 1.0), "fontsize": 7}
    options.update(kw)
    return ax.legend(handles, labels, borderaxespad=0.0, **options)
