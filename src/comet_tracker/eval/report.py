"""Scores, tables and plots from result files: ``comet-tracker report`` and the end of ``eval``.

Input: ``RESULTS/<tracker>/`` folders holding one result per sequence in any layout
``results.find_results`` reads (ours, pytracking's, got10k's, OTB-era text files), for any tracker:
ours or raw results published with other papers. Output (``--output``, default ``RESULTS``):

* ``<output>/<tracker>/metrics.json``: the contract schema of docs/design.md §6.4 (rates in [0, 1], OTB
  averages of per-sequence curves, ``fps`` null when a tracker has no time files) plus the overall
  curves and the conventions used, and the box-size errors of every block (below);
* ``<output>/report.md``: the overall table, the overall box-size table, the attribute tables in the
  layout of the COMET paper's Tables 3 and 4 (trackers as rows, ``Overall`` then attributes as
  columns; one table of precision at 20 px, the UAVDT-style table, and one of AUC, the VisDrone-style
  table; best value **bold**, second *italic*), the target-size table and the box-size errors per
  sequence; the same numbers as CSV (``overall.csv``, ``attributes_precision.csv``,
  ``attributes_auc.csv``, ``sizes.csv``, ``sequences.csv``; the box-size figures are extra columns of
  ``overall.csv`` and ``sequences.csv``);
* ``<output>/success.png``, ``precision.png``, ``norm_precision.png`` (paper Fig. 4 style legends).

Attribute rows use the sequence-level flags the dataset readers put in ``Sequence.attributes``
(boolean values only); each cell is the OTB mean over the sequences that have the attribute. The size
table slices *frames* by the ground truth's ``sqrt(w*h)`` (under 16 px, 16-32, 32-64, 64 and over) and
pools them: every frame in a slice counts once (several runs of a sequence share one vote), because a
per-sequence mean would let a sequence with two frames in a slice weigh as much as one with two hundred.

Box-size errors (``metrics`` module docstring, "Box-size errors") say whether boxes are too small
(shrinking onto part of the target), too large, or wrongly elongated, which centre error and IoU do not
tell apart. Every ``metrics.json`` block (``overall`` and each of ``sequences``) gets
``size_log_area_median``, ``size_log_area_p90``, ``size_log_area_bias`` (negative = too small),
``aspect_error_median`` (natural logs: ``exp()`` is the factor; ``null`` where a sequence has no usable
frame) and the counts ``size_frames``, ``size_invalid_frames`` (predictions with ``w`` or ``h <= 0``,
left out) and ``size_missing_frames`` (no prediction, left out). ``overall`` holds the mean of the
per-sequence figures (OTB: every sequence weighs the same) over the sequences with a usable frame,
``size_sequences`` of them, and ``size_skipped_sequences`` says how many had none.

Bad input: a result with too many rows is cut and one with too few is padded with "no prediction"
rows that fail every threshold, each with a ``ResultFileWarning``; a non-numeric cell is a
``ValueError`` naming the file and line; a missing result is a ``FileNotFoundError`` naming the files
that were looked for.

This module scores (:func:`score_tracker`, ``metrics.json``) and writes the report
(:func:`build_report`, :func:`run_report`); the tables' contents are ``report_tables``, their cells
``table_format``, the attribute and target-size breakdowns ``breakdowns`` (re-exported here).
"""
from __future__ import annotations

import json
import sys
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence as Seq

import numpy as np

from ..data.annotations import BrokenSequence
from ..data.sequence import Sequence
from ..files import check_output_dir
from .metrics import (
    ABSENT_RULES,
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS,
    SUCCESS_THRESHOLDS,
    Curves,
    FrameErrors,
    SizeErrors,
    LOST_IOU,
    LostStateCounts,
    lost_state_counts,
    curves_from_errors,
    frame_errors,
    frames_per_second,
    mean_curves,
    mean_size_errors,
    run_spread,
    size_errors,
)
from .breakdowns import PAPER_ATTRIBUTES, attribute_curves, attribute_names, size_curves
from .identity import check_identity, read_settings, sequence_digests
from .plots import plot_all
from .report_tables import report_tables, robustness_rows, robustness_table, size_table
from .results import (
    ResultFileWarning,
    atomic_write_text,
    expected_result_paths,
    find_results,
    fit_rows,
    read_boxes,
    read_states,
    read_times,
    state_path,
)

__all__ = [
    "SequenceScore",
    "TrackerScore",
    "PAPER_ATTRIBUTES",
    "score_tracker",
    "metrics_dict",
    "write_tracker_outputs",
    "attribute_names",
    "attribute_curves",
    "size_curves",
    "discover_trackers",
    "build_report",
    "run_report",
    "load_sequences",
]


def _mean_ms(seconds: list[float]) -> Optional[float]:
    """Mean of ``seconds`` in milliseconds; None for an empty list."""
    return 1000.0 * float(np.mean(seconds)) if seconds else None


@dataclass
class SequenceScore:
    """One tracker on one sequence: curves averaged over runs, per-run frame errors, speed, and
    (``size``, derived from ``errors``) the box-size errors averaged over runs."""

    name: str
    curves: Curves
    errors: list[FrameErrors]
    frames: int
    fps: Optional[float]
    timed_frames: int = 0
    seconds: float = 0.0
    lost: Optional[LostStateCounts] = None  # the tracker's "lost" state vs the truth, summed over runs
    init_seconds: list[float] = field(default_factory=list)  # row 0 of each run's time file
    run_auc: list[float] = field(default_factory=list)  # each run's AUC, in run order

    @property
    def init_ms(self) -> Optional[float]:
        """Mean first-frame initialisation time over the runs (ms); None without time files."""
        return _mean_ms(self.init_seconds)

    @cached_property
    def size(self) -> SizeErrors:
        """Box-size errors, averaged over the runs that have a usable frame."""
        return mean_size_errors(size_errors(e) for e in self.errors)

    @property
    def runs(self) -> int:
        return len(self.errors)


@dataclass
class TrackerScore:
    """One tracker on one dataset: per-sequence scores and the OTB-style overall curves and (``size``,
    derived from the sequences) box-size errors."""

    tracker: str
    dataset: str
    sequences: dict[str, SequenceScore]
    overall: Curves
    absent: str
    include_first: bool
    fps: Optional[float] = None
    frames: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    startup_s: Optional[float] = None  # median per-process start-up (startup.json); None without one

    @property
    def init_ms(self) -> Optional[float]:
        """Mean initialisation time over every run of every sequence (ms); None without time files."""
        return _mean_ms([t for s in self.sequences.values() for t in s.init_seconds])

    @cached_property
    def size(self) -> SizeErrors:
        """Overall box-size errors: the mean over the sequences with a usable frame (OTB)."""
        return mean_size_errors(s.size for s in self.sequences.values())

    @cached_property
    def run_auc(self) -> list[float]:
        """Each run's overall AUC (the mean over sequences of that run's AUC), for the runs every sequence
        has: their mean is the overall AUC, their spread what another set of runs could give."""
        n = min((len(s.run_auc) for s in self.sequences.values()), default=0)
        return [float(np.mean([s.run_auc[k] for s in self.sequences.values()])) for k in range(n)]

    @cached_property
    def lost(self) -> Optional[LostStateCounts]:
        """``lost``-state counts pooled over the sequences with state files; None without any."""
        have = [s.lost for s in self.sequences.values() if s.lost is not None]
        return sum(have, LostStateCounts()) if have else None


def _include_first(dataset: str) -> bool:
    # GOT-10k's toolkit scores from the second frame on; OTB, pytracking and the UAV toolkits from the first.
    return dataset.lower().replace("-", "") != "got10k"


def _score_sequence(
    seq: Sequence, tracker_dir: Path, tracker: str, dataset: str, absent: str, include_first: bool
) -> SequenceScore:
    runs = find_results(tracker_dir, seq.name)
    if not runs:
        looked = ", ".join(str(p) for p in expected_result_paths(tracker_dir, seq.name))
        raise FileNotFoundError(f"no result for sequence {seq.name!r} of tracker {tracker!r}: expected {looked}")
    errors: list[FrameErrors] = []
    curves: list[Curves] = []
    times_all: list[np.ndarray] = []
    lost: Optional[LostStateCounts] = None
    for run in runs:
        boxes = fit_rows(read_boxes(run.boxes), len(seq), run.boxes)
        sp = state_path(run.boxes)
        if sp.is_file():
            states, _ = read_states(sp)
            c = lost_state_counts(states, boxes, seq.boxes, seq.visible)
            lost = c if lost is None else lost + c
        err = frame_errors(
            boxes,
            seq.boxes,
            seq.visible,
            absent=absent,  # type: ignore[arg-type]
            dataset=dataset,
            include_first=include_first,
            name=f"{tracker}/{seq.name}",
        )
        errors.append(err)
        curves.append(curves_from_errors(err, name=f"{tracker}/{seq.name}"))
        t = read_times(run.times, run.time_column)
        if t is not None:
            times_all.append(t)
    # row 0 is the initialisation: reported as init_ms, not counted in the tracking frame rate
    times = np.concatenate([t[1:] for t in times_all]) if times_all else None
    inits = [float(t[0]) for t in times_all if t.size and np.isfinite(t[0]) and t[0] > 0]
    fps = frames_per_second(times)
    timed = times[np.isfinite(times) & (times > 0)] if times is not None else np.zeros(0)
    return SequenceScore(
        name=seq.name,
        curves=mean_curves(curves),
        errors=errors,
        frames=len(seq),
        fps=fps,
        timed_frames=int(timed.size),
        seconds=float(timed.sum()),
        lost=lost,
        init_seconds=inits,
        run_auc=[c.auc for c in curves],
    )


def score_tracker(
    tracker_dir: str | Path,
    sequences: Seq[Sequence],
    *,
    tracker: Optional[str] = None,
    dataset: str = "",
    absent: str = "exclude",
) -> TrackerScore:
    """Score the results in ``tracker_dir`` on ``sequences`` (every sequence must have a result).

    All missing results are reported together in one ``FileNotFoundError``.
    """
    if absent not in ABSENT_RULES:
        raise ValueError(f"absent: expected one of {', '.join(ABSENT_RULES)}, got {absent!r}")
    d = Path(tracker_dir)
    name = tracker or d.name
    if not sequences:
        raise ValueError(f"{name}: no sequences to score")
    include_first = _include_first(dataset)
    scores: dict[str, SequenceScore] = {}
    missing: list[str] = []
    for seq in sequences:
        try:
            scores[seq.name] = _score_sequence(seq, d, name, dataset, absent, include_first)
        except FileNotFoundError as exc:
            if not str(exc).startswith("no result for sequence"):
                raise
            missing.append(str(exc))
    if missing:
        more = f" (and {len(missing) - 5} more)" if len(missing) > 5 else ""
        raise FileNotFoundError("; ".join(missing[:5]) + more)
    overall = mean_curves([s.curves for s in scores.values()])
    timed = sum(s.timed_frames for s in scores.values())
    seconds = sum(s.seconds for s in scores.values())
    return TrackerScore(
        tracker=name,
        dataset=dataset,
        sequences=scores,
        overall=overall,
        absent=absent,
        include_first=include_first,
        fps=(timed / seconds) if seconds > 0 else None,
        frames=sum(s.frames for s in scores.values()),
        startup_s=read_startup(d),
    )


def read_startup(tracker_dir: str | Path) -> Optional[float]:
    """Median start-up seconds over the processes in ``tracker_dir/startup.json``; None without one."""
    try:
        doc = json.loads((Path(tracker_dir) / "startup.json").read_text(encoding="utf-8"))
        vals = [float(e["seconds"]) for e in doc.get("processes", [])]
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None
    vals = [v for v in vals if np.isfinite(v) and v >= 0]
    return float(np.median(vals)) if vals else None


def _lost_summary(c: Optional[LostStateCounts]) -> dict[str, Any]:
    if c is None:
        return {}
    nan_none = lambda v: None if not np.isfinite(v) else float(v)  # noqa: E731
    return {"lost_precision": nan_none(c.precision), "lost_recall": nan_none(c.recall),
            "lost_reported_frames": c.reported, "lost_actual_frames": c.actual, "state_frames": c.frames}


def _summary(
    curves: Curves, fps: Optional[float], frames: int, size: SizeErrors, overall: bool = False,
    lost: Optional[LostStateCounts] = None, init_ms: Optional[float] = None, run_auc: Seq[float] = (),
) -> dict[str, Any]:
    out: dict[str, Any] = curves.scores()
    out.update(run_spread(run_auc))
    out["fps"] = None if fps is None else float(fps)
    out["init_ms"] = None if init_ms is None else float(init_ms)
    out["frames"] = int(frames)
    out["scored_frames"] = int(curves.frames)
    out.update(size.to_dict())
    if overall:
        out["size_sequences"] = int(size.items)
        out["size_skipped_sequences"] = int(size.skipped)
    out.update(_lost_summary(lost))
    return out


def metrics_dict(score: TrackerScore) -> dict[str, Any]:
    """The ``metrics.json`` document (docs/design.md §6.4 schema, plus curves and conventions)."""
    runs = sorted({s.runs for s in score.sequences.values()})
    return {
        "tracker": score.tracker,
        "dataset": score.dataset,
        "overall": {**_summary(score.overall, score.fps, score.frames, score.size, overall=True, lost=score.lost,
                               init_ms=score.init_ms, run_auc=score.run_auc), "startup_s": score.startup_s},
        "sequences": {
            n: _summary(s.curves, s.fps, s.frames, s.size, lost=s.lost, init_ms=s.init_ms, run_auc=s.run_auc)
            for n, s in score.sequences.items()
        },
        "runs": runs[-1] if runs else 0,
        "conventions": {
            "average": "mean of per-sequence curves (OTB); runs averaged per sequence",
            "precision": "centre error <= threshold, thresholds 0..50 px, score at 20 px",
            "norm_precision": "normalised centre error <= threshold, 0..0.5 step 0.01, score at 0.2",
            "success": "IoU > threshold (strict), 21 thresholds 0..1, success_rate at 0.5, auc = mean",
            "absent": score.absent,
            "include_first_frame": score.include_first,
            "fps": "tracked frames / their tracker seconds (the initialisation frame, row 0 of the time file, "
                   "excluded; image decoding never timed); null without time files",
            "init_ms": "mean time of initialize() on the first frame, over runs (and sequences)",
            "auc_runs": "each run's AUC in run order (overall: the mean over sequences of that run's AUC, for "
                        "the runs every sequence has; their mean is auc); auc_run_sd = their sample standard "
                        "deviation (null below two runs): how far another set of runs, or a change that only "
                        "moves floating-point rounding, can move auc",
            "startup_s": "median over processes of the one-time start-up (startup.json: building the first "
                         "tracker of a process and its first frames); null without startup.json",
            "size": "on counted frames with a valid GT and a finite prediction with w, h > 0: "
                    "size_log_area_median / _p90 = median / 90th percentile (linear) of |log(pred area / GT area)|, "
                    "size_log_area_bias = median of the signed log area ratio (negative: boxes too small), "
                    "aspect_error_median = median |log((pred w/h) / (GT w/h))|; natural logs, exp() is the "
                    "factor; runs averaged per sequence; overall = mean over sequences with a usable frame "
                    "(size_sequences), the others skipped (size_skipped_sequences); null where none",
            "lost": "where <seq>_state.txt exists: on frames after the first, lost_precision = frames the "
                    f"tracker called lost that were truly lost / frames it called lost, lost_recall = / truly lost "
                    f"frames; truly lost = target not visible or IoU < {LOST_IOU}; pooled over runs and sequences",
        },
        "curves": score.overall.to_dict(),
        "thresholds": {
            "precision": PRECISION_THRESHOLDS.tolist(),
            "norm_precision": NORM_PRECISION_THRESHOLDS.tolist(),
            "success": SUCCESS_THRESHOLDS.tolist(),
        },
        **score.extra,
    }


def write_tracker_outputs(score: TrackerScore, folder: str | Path, plots: bool = True) -> Path:
    """Write ``folder/metrics.json`` (and the tracker's own three plots); returns the JSON path."""
    d = Path(folder)
    path = atomic_write_text(d / "metrics.json", json.dumps(metrics_dict(score), indent=2) + "\n")
    if plots:
        plot_all({score.tracker: score.overall}, d, score.dataset)
    return path


# --------------------------------------------------------------------------------------------------
# the report
# --------------------------------------------------------------------------------------------------
def discover_trackers(results: str | Path) -> list[str]:
    """Sub-folders of ``results`` holding ``.txt`` files (directly or one level down), sorted."""
    root = Path(results)
    found = []
    for d in sorted(root.iterdir()):
        if not d.is_dir() or d.name.startswith((".", "_")):
            continue
        if any(d.glob("*.txt")) or any(d.glob("*/*.txt")):
            found.append(d.name)
    return found


def build_report(
    results: str | Path,
    sequences: Seq[Sequence],
    *,
    dataset: str = "",
    trackers: Optional[Seq[str]] = None,
    output: Optional[str | Path] = None,
    absent: str = "exclude",
    root: Optional[str | Path] = None,
    labels: Optional[Mapping[str, str]] = None,
) -> dict[str, Any]:
    """Score every tracker, write metrics, tables and plots; returns ``{"scores", "files", "tables"}``.

    A tracker folder whose ``settings.json`` (written by ``eval``) records other data for any of
    ``sequences`` is refused with a ``ValueError`` (``eval/identity.py``) before anything is written.
    ``labels`` names ``results`` and ``root`` in messages (the CLI: ``--results``, ``--root``).
    """
    name_of = dict(labels or {})
    res = Path(results)
    if not res.is_dir():
        raise FileNotFoundError(f"{name_of.get('results', 'results')}: folder not found: {res}")
    out = Path(output) if output is not None else res
    names = list(trackers) if trackers else discover_trackers(res)
    if not names:
        raise FileNotFoundError(f"{name_of.get('results', 'results')} {res}: no tracker folders with result files (<tracker>/<sequence>.txt)")
    per_tracker: dict[str, list[Sequence]] = {}
    for n in names:
        if not (res / n).is_dir():
            raise FileNotFoundError(f"tracker {n!r}: results folder not found: {res / n}")
        settings = read_settings(res / n)
        per_tracker[n] = sequences_for_results(res / n, sequences, settings)
        check_identity(res / n, sequence_digests(per_tracker[n]), settings,
                       root if root is not None else "this dataset", name_of.get("root", "root"))
    scores = [score_tracker(res / n, per_tracker[n], tracker=n, dataset=dataset, absent=absent) for n in names]
    written: list[Path] = []
    for s in scores:
        written.append(write_tracker_outputs(s, out / s.tracker, plots=False))
    tables = report_tables(scores, sequences, dataset)
    for fname, text in tables.items():
        written.append(atomic_write_text(out / fname, text))
    written += plot_all({s.tracker: s.overall for s in scores}, out, dataset)
    return {"scores": scores, "files": written, "tables": tables}


def sequences_for_results(folder: str | Path, sequences: Seq[Sequence],
                          settings: Optional[Mapping[str, Any]] = None) -> list[Sequence]:
    """The sequences a results folder is scored on: ``sequences``, perturbed as its ``settings.json``
    (``settings``, read from ``folder`` when not given) says when ``eval --perturb`` made it
    (sequences that could not take the perturbation are left out, as ``eval`` left them out)."""
    from .perturb import parse_perturbations, perturb_sequences_or_report

    if settings is None:
        settings = read_settings(folder) or {}
    label = settings.get("perturbations")
    if not label:
        return list(sequences)
    perts = parse_perturbations(str(label).split("+"))
    return perturb_sequences_or_report(sequences, perts)[0]


def load_sequences(
    dataset: str, root: Path, names: Optional[Seq[str]], options: Optional[Mapping[str, Any]] = None,
    broken: Optional[list[BrokenSequence]] = None, labels: Optional[Mapping[str, str]] = None,
) -> list[Sequence]:
    """The sequences ``eval`` and ``report`` score: ``load_dataset`` plus errors that name the argument.

    With a ``broken`` list, sequences that cannot be read (empty or malformed ground truth, no
    frames) are appended to it and left out instead of failing the whole dataset; when none at all
    can be read that is still an error, listing why. ``labels`` names ``root``, ``sequences`` and
    ``dataset_options`` in messages (the CLI: ``--root``, ``--sequences``, ``--dataset-option``).
    """
    from ..data import collect_broken, load_dataset

    name_of = dict(labels or {})
    root_name = name_of.get("root", "root")
    if not Path(root).is_dir():
        raise FileNotFoundError(f"{root_name}: dataset root not found: {root}")
    sink: list[BrokenSequence] = []
    try:
        if broken is None:
            seqs = load_dataset(dataset, root, sequences=names, **dict(options or {}))
        else:
            with collect_broken() as sink:
                seqs = load_dataset(dataset, root, sequences=names, **dict(options or {}))
            broken.extend(sink)
    except TypeError as exc:  # an option the reader does not take
        raise ValueError(f"{name_of.get('dataset_options', 'dataset_options')}: {dataset} does not take {sorted(options or {})}: {exc}") from None
    if not seqs:
        if sink:
            why = "; ".join(f"{b.name}: {b.reason}" for b in sink[:5])
            raise ValueError(f"{root_name} {root}: none of the {len(sink)} {dataset} sequences can be read ({why})")
        raise FileNotFoundError(f"{root_name} {root}: no {dataset} sequences found")
    if names:
        missing = sorted(set(names) - {s.name for s in seqs} - {b.name for b in sink})
        if missing:
            raise ValueError(f"{name_of.get('sequences', 'sequences')}: not in {dataset} at {root}: {', '.join(missing)}")
    return seqs


def _show_warning(message: Any, category: Any, filename: str, lineno: int, file: Any = None, line: Any = None) -> None:
    print(f"warning: {message}", file=sys.stderr)


def run_report(
    results: str | Path,
    dataset: str,
    root: str | Path,
    *,
    trackers: Optional[Seq[str]] = None,
    output: Optional[str | Path] = None,
    sequences: Optional[Seq[str]] = None,
    dataset_options: Optional[Mapping[str, Any]] = None,
    absent: str = "exclude",
    labels: Optional[Mapping[str, str]] = None,
) -> dict[str, Any]:
    """``comet-tracker report``: score existing result files, write metrics, tables and plots, print the tables.

    ``results`` holds ``<tracker>/<sequence>.txt`` folders (``trackers``; default: every sub-folder);
    ``output`` defaults to ``results``; ``sequences`` keeps only these names; ``dataset_options`` are
    the reader's keyword options, as given to ``eval``; ``labels`` names the arguments in messages
    (the CLI: its flags). Sequences that cannot be read are listed and left out. Returns
    :func:`build_report`'s dict plus ``"broken"``, those sequences (the CLI exits 1 when any).
    """
    absent = absent or "exclude"
    name_of = dict(labels or {})
    check_output_dir(output if output is not None else results, name_of.get("output", "output"))
    broken: list[BrokenSequence] = []
    seqs = load_sequences(dataset, Path(root), sequences, dataset_options, broken=broken, labels=labels)
    for b in broken:
        print(f"report: sequence {b.name} cannot be read and is left out: {b.reason}", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.simplefilter("always", ResultFileWarning)
        warnings.showwarning = _show_warning
        rep = build_report(results, seqs, dataset=dataset, trackers=trackers, output=output, absent=absent,
                           root=Path(root), labels=labels)
    out = Path(output) if output is not None else Path(results)
    md = rep["tables"]["report.md"]
    overall = md.split("## Overall\n", 1)[1].split("\n## ", 1)[0]
    print(overall.strip())
    robust = robustness_rows(rep["scores"])
    if robust:
        print("\nRobustness (clean vs perturbed):")
        print(robustness_table(robust).strip())
    print("\nBox size (natural-log ratios to the GT, factor in brackets; area bias < 0: boxes too small):")
    print(size_table(rep["scores"]).strip())
    print(f"report: {out / 'report.md'} (tables, CSV and plots in {out})", file=sys.stderr)
    if broken:
        print(f"report: {len(broken)} sequence(s) could not be read and are not in the tables: "
              + ", ".join(b.name for b in broken), file=sys.stderr)
    rep["broken"] = broken
    return rep
