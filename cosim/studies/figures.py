"""Figure helpers shared by the studies: colours, legends outside, point labels, grids.

A figure with a dozen PWM frequencies or commands stays readable: every series gets its
own colour (evenly spaced on a perceptually uniform map, not the 10-colour cycle that
repeats), the legend sits to the right of the axes, where it hides no data, every point
of a scatter can carry its own label without labels overprinting each other, and many
panels go into a grid of rows and columns instead of one long row.
"""

from __future__ import annotations

from typing import Any

__all__ = ["series_colours", "legend_outside", "label_points", "grid_of"]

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


def grid_of(n: int, columns: int = 3) -> tuple[int, int]:
    """``(rows, columns)`` of a grid holding ``n`` panels, at most ``columns`` wide."""
    cols = max(1, min(n, columns))
    return -(-n // cols), cols


def label_points(ax: Any, xs, ys, labels, *, fontsize: float = 6.0, gap: float = 1.25) -> list:
    """Write ``labels[k]`` to the right of point ``(xs[k], ys[k])``, none over another.

    Labels of points close together (horizontally within 40 px) are stacked at least
    ``gap`` line heights apart, with a thin leader line to their point when moved. Call
    after the axes' limits are final. Returns the text artists, one per point.
    """
    import numpy as np

    ax.figure.canvas.draw_idle()
    pts = ax.transData.transform(np.column_stack([xs, ys]).astype(float))
    step = fontsize * gap * ax.figure.dpi / 72.0  # one label height in pixels
    order = np.lexsort((pts[:, 1], np.round(pts[:, 0] / 40.0)))
    placed = pts[:, 1].copy()
    for i, k in enumerate(order):
        for j in order[:i]:
            if abs(pts[j, 0] - pts[k, 0]) < 40.0 and placed[k] - placed[j] < step:
                placed[k] = placed[j] + step
    texts = []
    for k, label in enumerate(labels):
        rise = placed[k] - pts[k, 1]  # pixels above the point
        moved = rise > 0.5
        texts.append(
            ax.annotate(
                label,
                (xs[k], ys[k]),
                xytext=(6, rise * 72.0 / ax.figure.dpi),  # offset in points
                textcoords="offset points",
                fontsize=fontsize,
                va="center",
                arrowprops={"arrowstyle": "-", "lw": 0.4, "color": "0.5"} if moved else None,
            )
        )
    return texts
