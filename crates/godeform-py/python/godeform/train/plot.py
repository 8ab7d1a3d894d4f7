"""The loss curves of a run as a PNG: one panel per logged quantity (the total, each term
of the objective, the learning rate) against the step, on a log scale where positive."""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["plot_curves"]

PANELS = ("loss", "flow_matching", "chamfer", "laplacian", "arap", "regularization", "silhouette", "correspondence", "lr")


def plot_curves(log: str | Path, png: str | Path) -> bool:
    """Draws ``log`` (JSON lines of :func:`godeform.train.train`) into ``png`` (written to a
    temporary file and renamed). Returns False, writing nothing, when the log is empty."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log, png = Path(log), Path(png)
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.exists() else []
    if not records:
        return False
    panels = [p for p in PANELS if any(p in r for r in records)]
    cols = 4
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
    for ax, name in zip(axes.flat, panels):
        points = [(r["step"], r[name]) for r in records if name in r and r[name] == r[name]]
        steps, values = zip(*points) if points else ((), ())
        ax.plot(steps, values, linewidth=1)
        if values and min(values) > 0:
            ax.set_yscale("log")
        ax.set_title(name)
        ax.set_xlabel("step")
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    fig.tight_layout()
    tmp = png.with_name(f".{png.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, png)
    return True
