"""Line plots (loss curves, benchmark curves) as PNG. Uses matplotlib when installed (extra ``plot``);
otherwise a plain numpy raster without text, so training never fails for want of a plotting library."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .render import draw_line, write_png

COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def save_plot(path: str | Path, curves: dict[str, tuple[list, list]], title: str = "", xlabel: str = "",
              ylabel: str = "", log_y: bool = False) -> None:
    """curves: name -> (xs, ys). Writes a PNG."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        write_png(path, raster_plot(curves, log_y))
        return
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for name, (xs, ys) in curves.items():
        ax.plot(xs, ys, marker="o" if len(xs) < 20 else None, label=name)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    if log_y:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def raster_plot(curves: dict[str, tuple[list, list]], log_y: bool = False, size=(400, 640)) -> np.ndarray:
    """(H, W, 3) uint8 line plot, axes box only."""
    H, W = size
    img = np.full((H, W, 3), 255, np.uint8)
    pts = {k: (np.asarray(x, float), np.log10(np.maximum(y, 1e-12)) if log_y else np.asarray(y, float))
           for k, (x, y) in curves.items() if len(x)}
    if not pts:
        return img
    xs = np.concatenate([p[0] for p in pts.values()])
    ys = np.concatenate([p[1] for p in pts.values()])
    x0, x1, y0, y1 = xs.min(), max(xs.max(), xs.min() + 1e-9), ys.min(), max(ys.max(), ys.min() + 1e-9)
    m = 20
    to_px = lambda x, y: (m + (x - x0) / (x1 - x0) * (W - 2 * m), H - m - (y - y0) / (y1 - y0) * (H - 2 * m))  # noqa: E731
    for a, b in [((m, m), (m, H - m)), ((m, H - m), (W - m, H - m))]:
        draw_line(img, a, b, (0, 0, 0), 1)
    for i, (x, y) in enumerate(pts.values()):
        u, v = to_px(x, y)
        for k in range(len(u) - 1):
            draw_line(img, (u[k], v[k]), (u[k + 1], v[k + 1]), COLORS[i % len(COLORS)], 2)
    return img
