"""OTB-style precision, normalised-precision and success plots (PNG, matplotlib's Agg canvas).

As in the COMET paper's Fig. 4 (and the OTB toolkit), each legend entry carries the tracker's score:
AUC on the success plot, precision at 20 px on the precision plot, normalised precision at 0.2 on the
normalised-precision plot; trackers are listed best first. Figures are drawn on an explicit Agg canvas,
so nothing touches pyplot's global state or needs a display.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional

import numpy as np

from ..files import atomic_open
from .metrics import NORM_PRECISION_THRESHOLDS, PRECISION_THRESHOLDS, SUCCESS_THRESHOLDS, Curves

__all__ = ["plot_success", "plot_precision", "plot_norm_precision", "plot_all"]

_STYLES = ["-", "--", "-.", ":"]


def _save(fig, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=150, bbox_inches="tight")
    return path


def _plot(
    curves: Mapping[str, Curves],
    path: str | Path,
    x: np.ndarray,
    attr: str,
    score: str,
    xlabel: str,
    ylabel: str,
    title: str,
    score_name: str,
) -> Path:
    from matplotlib.figure import Figure

    if not curves:
        raise ValueError("plot: no trackers to plot")
    order = sorted(curves, key=lambda n: -getattr(curves[n], score))
    fig = Figure(figsize=(5.2, 4.0))
    ax = fig.add_subplot(1, 1, 1)
    for i, name in enumerate(order):
        c = curves[name]
        ax.plot(
            x,
            getattr(c, attr),
            _STYLES[(i // 10) % len(_STYLES)],
            linewidth=1.6,
            label=f"{name} [{getattr(c, score):.3f}]",
        )
    ax.set_xlim(float(x[0]), float(x[-1]))
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.4)
    ax.legend(loc="lower right" if attr != "success" else "lower left", fontsize=8, title=score_name,
              title_fontsize=8)
    return _save(fig, Path(path))


def plot_success(curves: Mapping[str, Curves], path: str | Path, dataset: str = "") -> Path:
    """Success plot (IoU thresholds 0..1, 21 points); legend: AUC."""
    title = f"Success plots of OPE{' on ' + dataset if dataset else ''}"
    return _plot(curves, path, SUCCESS_THRESHOLDS, "success", "auc", "Overlap threshold", "Success rate",
                 title, "AUC")


def plot_precision(curves: Mapping[str, Curves], path: str | Path, dataset: str = "") -> Path:
    """Precision plot (centre-error thresholds 0..50 px); legend: precision at 20 px."""
    title = f"Precision plots of OPE{' on ' + dataset if dataset else ''}"
    return _plot(curves, path, PRECISION_THRESHOLDS, "precision", "precision_score",
                 "Location error threshold (px)", "Precision", title, "P@20px")


def plot_norm_precision(curves: Mapping[str, Curves], path: str | Path, dataset: str = "") -> Path:
    """Normalised precision plot (thresholds 0..0.5); legend: normalised precision at 0.2."""
    title = f"Normalized precision plots of OPE{' on ' + dataset if dataset else ''}"
    return _plot(curves, path, NORM_PRECISION_THRESHOLDS, "norm_precision", "norm_precision_score",
                 "Normalized location error threshold", "Normalized precision", title, "NP@0.2")


def plot_all(curves: Mapping[str, Curves], folder: str | Path, dataset: str = "",
             prefix: Optional[str] = None) -> list[Path]:
    """The three plots into ``folder`` as ``[prefix_]success.png``, ``precision.png``, ``norm_precision.png``."""
    d = Path(folder)
    p = f"{prefix}_" if prefix else ""
    return [
        plot_success(curves, d / f"{p}success.png", dataset),
        plot_precision(curves, d / f"{p}precision.png", dataset),
        plot_norm_precision(curves, d / f"{p}norm_precision.png", dataset),
    ]
