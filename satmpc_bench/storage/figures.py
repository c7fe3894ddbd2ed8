"""Figures to files: the one place a figure is written (PNG and PDF), so that the
reporting layer only draws."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from matplotlib.figure import Figure


def save_figures(figs: Mapping[str, Figure], out: Path) -> list[Path]:
    """Each figure as PNG and PDF into ``out`` (created; each figure closed afterwards);
    the files written, in order."""
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in figs.items():
        for ext in ("png", "pdf"):
            path = out / f"{name}.{ext}"
            fig.savefig(path, dpi=200)
            written.append(path)
        plt.close(fig)
    return written
