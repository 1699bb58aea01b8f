"""Evaluation toolkit: OPE metrics, benchmark runner, OpenCV peers, reports, tables and plots.

* ``metrics``: precision / normalised precision / success curves, AUC, absent-frame conventions;
* ``results``: result-file layouts (writing atomically, reading OTB / pytracking / got10k files);
* ``peers``: ``csrt``, ``kcf``, ``nano``, ``vit`` behind the ``initialize`` / ``track`` protocol;
* ``runner``: :class:`~comet_tracker.eval.runner.Experiment`, what ``comet-tracker eval`` runs, on the
  engine in ``execution`` (:func:`evaluate`); ``perturb``: the robustness perturbations;
* ``report``: ``comet-tracker report`` (:func:`run_report`), its tables in ``report_tables`` (formatting
  in ``table_format``, per-attribute and per-size curves in ``breakdowns``); ``plots``: PNG figures;
* ``calibration``, ``size_transfer``: head quality and Algorithm 2's size response on held-out frames;
  ``state_fit``: fitting the calibrated lost state; ``speed``: ``comet-tracker bench``.

Submodules are imported on first use, so ``import comet_tracker.eval`` stays cheap.
"""
from __future__ import annotations

import importlib
from typing import Any

__all__ = ["metrics", "results", "peers", "execution", "runner", "report", "plots", "sequence_curves", "mean_curves",
           "create_peer", "evaluate", "Experiment", "ExperimentResult", "build_report", "run_report"]

_LAZY = {
    "sequence_curves": "metrics",
    "mean_curves": "metrics",
    "create_peer": "peers",
    "evaluate": "execution",
    "Experiment": "runner",
    "ExperimentResult": "runner",
    "build_report": "report",
    "run_report": "report",
}


def __getattr__(name: str) -> Any:
    if name in ("metrics", "results", "peers", "execution", "runner", "report", "plots"):
        return importlib.import_module(f"{__name__}.{name}")
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
