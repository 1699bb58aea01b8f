"""The tables of ``report.md`` and the CSV files beside it, from the trackers' scores.

:func:`report_tables` returns every file's text (``overall.csv``, ``robustness.csv`` when there are
perturbed results, ``attributes_precision.csv``, ``attributes_auc.csv``, ``sizes.csv``,
``sequences.csv`` and ``report.md``); ``report.build_report`` writes them. ``report.md`` is built
section by section, in this order, each section a function that also gives its CSV files:
overall, lost state, robustness (each ``<tracker>@<perturbation>`` beside the clean ``<tracker>``),
box size, the attribute tables (paper Tables 3 and 4), target sizes, box size per sequence.
The numbers come from ``report.TrackerScore`` and ``breakdowns``; the formatting from ``table_format``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Sequence as Seq

from ..data.sequence import Sequence
from .breakdowns import attribute_curves, attribute_names, size_curves
from .metrics import LOST_IOU, SIZE_BINS, SIZE_ERROR_KEYS, Curves, SizeErrors, run_spread
from .table_format import csv_text, log_factor, markdown_table, percent, score_columns

if TYPE_CHECKING:  # pragma: no cover
    from .report import TrackerScore

__all__ = ["report_tables", "robustness_rows", "robustness_table", "size_table"]

# what one section gives: its lines of report.md and its CSV files (name -> text)
_Section = tuple[list[str], dict[str, str]]

_SIZE_HEADERS = ["Area err. median", "Area err. p90", "Area bias", "Aspect err. median"]
_SIZE_COUNT_HEADERS = ["Size frames", "w/h <= 0", "No box"]
_SIZE_COUNT_KEYS = ["size_frames", "size_invalid_frames", "size_missing_frames"]
_SIZE_NOTE = (
    "Natural-log ratios to the ground truth, with the factor `exp()` in brackets: area error = "
    "`|log(pred area / GT area)|` per frame (median and 90th percentile), area bias = median signed log "
    "area ratio (**negative: boxes too small**, shrinking onto part of the target; positive: too large), "
    "aspect error = `|log((pred w/h) / (GT w/h))|` (median). Lower is better; the bias is best at 0. "
    "Computed on the scored frames with a visible target and a predicted box with w, h > 0; predictions "
    "with w or h <= 0 (`w/h <= 0`) and missing ones (`No box`) are left out and counted. Overall figures "
    "are means over sequences (OTB) of the per-sequence figures; sequences without a usable frame are "
    "skipped and counted.\n"
)


def _size_cells(e: SizeErrors) -> list[str]:
    """The box-size cells of one row: the four log ratios with their factors, then the three counts."""
    return [log_factor(v) for v in e.values()] + [str(e.frames), str(e.invalid_frames), str(e.missing_frames)]


def size_table(scores: Seq[TrackerScore]) -> str:
    """Markdown table of the overall box-size errors, one row per tracker."""
    rows = []
    for s in scores:
        z = s.size
        seqs = f"{z.items}" + (f" ({z.skipped} skipped: no usable frame)" if z.skipped else "")
        rows.append([s.tracker, *_size_cells(z), seqs])
    return markdown_table(["Tracker", *_SIZE_HEADERS, *_SIZE_COUNT_HEADERS, "Sequences"], rows)


def robustness_rows(scores: Seq[TrackerScore]) -> list[list[str]]:
    """``[tracker, perturbation, clean P@20, perturbed P@20, clean AUC, perturbed AUC, AUC change]``
    for every ``<tracker>@<perturbation>`` result beside a clean ``<tracker>`` one (clean "-" if absent)."""
    by_name = {s.tracker: s for s in scores}
    rows = []
    for s in scores:
        base, sep, label = s.tracker.partition("@")
        if not sep:
            continue
        clean = by_name.get(base)
        c_p = "-" if clean is None else percent(clean.overall.precision_score)
        c_a = "-" if clean is None else percent(clean.overall.auc)
        delta = "-" if clean is None else f"{100 * (s.overall.auc - clean.overall.auc):+.1f}"
        rows.append([base, label, c_p, percent(s.overall.precision_score), c_a, percent(s.overall.auc), delta])
    return rows


def robustness_table(rows: list[list[str]]) -> str:
    """Markdown table of :func:`robustness_rows`."""
    return markdown_table(["Tracker", "Perturbation", "P@20 clean", "P@20 perturbed", "AUC clean", "AUC perturbed",
                           "AUC change"], rows)


def _header(scores: Seq[TrackerScore], sequences: Seq[Sequence], dataset: str) -> _Section:
    """The title and the conventions every table follows (the absent rule is the first tracker's)."""
    conv = scores[0]
    return [
        f"# Results on {dataset or 'the dataset'} ({len(sequences)} sequences)\n",
        "Precision at 20 px (centre error <= 20), normalised precision at 0.2, success rate at IoU > 0.5 "
        "and AUC (mean success over 21 IoU thresholds), as % of frames; overall figures are means of "
        f"per-sequence curves (OTB). Absent-target frames: `{conv.absent}`. Best **bold**, second *italic*.\n",
    ], {}


def _overall(scores: Seq[TrackerScore]) -> _Section:
    """The overall table (with speed and frames); ``overall.csv`` adds the box-size figures."""
    o_cols = [[s.overall.precision_score for s in scores], [s.overall.norm_precision_score for s in scores],
              [s.overall.success_rate for s in scores], [s.overall.auc for s in scores]]
    rows = []
    spreads = [run_spread(s.run_auc) for s in scores]
    for s, c, sp in zip(scores, score_columns(o_cols), spreads):
        fps = "-" if s.fps is None else f"{s.fps:.1f}"
        runs = str(len(sp["auc_runs"])) + ("" if sp["auc_run_sd"] is None else f" (AUC sd {100 * sp['auc_run_sd']:.1f})")
        rows.append([s.tracker, *c, fps, str(s.frames), runs])
    md = ["## Overall\n", markdown_table(["Tracker", "P@20", "NP@0.2", "S@0.5", "AUC", "FPS", "Frames", "Runs"], rows)]
    sizes = [s.size for s in scores]
    overall_csv = csv_text(
        ["tracker", "precision", "norm_precision", "success_rate", "auc", "fps", "frames",
         *SIZE_ERROR_KEYS, *_SIZE_COUNT_KEYS, "size_sequences", "size_skipped_sequences", "runs", "auc_run_sd"],
        [[s.tracker, *s.overall.scores().values(), s.fps, s.frames, *z.scores().values(),
          *z.counts().values(), z.items, z.skipped, len(sp["auc_runs"]), sp["auc_run_sd"]]
         for s, z, sp in zip(scores, sizes, spreads)],
    )
    return md, {"overall.csv": overall_csv}


def _lost_state(scores: Seq[TrackerScore]) -> _Section:
    """How well the ``lost`` state says the target is lost, for the trackers with state files."""
    rows = [[s.tracker, percent(s.lost.precision), percent(s.lost.recall), str(s.lost.reported), str(s.lost.actual),
             str(s.lost.frames)] for s in scores if s.lost is not None]
    if not rows:
        return [], {}
    return [
        "## Lost state\n",
        f"Does the tracker's `lost` state mean the target is lost? Truly lost: not visible, or IoU < {LOST_IOU}. "
        "Precision: share of `lost` frames truly lost; recall: share of truly lost frames called `lost` "
        "(frames after the first, pooled).\n",
        markdown_table(["Tracker", "Precision", "Recall", "Said lost", "Truly lost", "Frames"], rows),
    ], {}


def _robustness(scores: Seq[TrackerScore]) -> _Section:
    """Perturbed results beside the clean ones (``robustness.csv``); nothing without perturbed results."""
    robust = robustness_rows(scores)
    if not robust:
        return [], {}
    md = [
        "## Robustness\n",
        "Each `<tracker>@<perturbation>` result (``eval --perturb``) beside the same tracker's clean result; "
        "perturbed figures score the perturbed ground truth (occluded and out-of-view frames count as "
        "absent). AUC change in points.\n",
        robustness_table(robust),
    ]
    return md, {"robustness.csv": csv_text(["tracker", "perturbation", "precision_clean", "precision_perturbed",
                                            "auc_clean", "auc_perturbed", "auc_change_points"], robust)}


def _box_size(scores: Seq[TrackerScore]) -> _Section:
    """The overall box-size table with the note on what its figures mean."""
    return ["## Box size\n", _SIZE_NOTE, size_table(scores)], {}


def _attributes(scores: Seq[TrackerScore], sequences: Seq[Sequence], dataset: str) -> _Section:
    """Paper Tables 3 (precision at 20 px) and 4 (AUC): trackers as rows, ``Overall`` then attributes."""
    names = [s.tracker for s in scores]
    attrs = attribute_names(sequences, dataset)
    per = [attribute_curves(s, sequences, attrs) for s in scores]
    counts = {a: per[0][a][1] for a in attrs} if per else {}
    md: list[str] = []
    files: dict[str, str] = {}
    tables: tuple[tuple[str, str, Callable[[Curves], float]], ...] = (
        ("precision", "Precision at 20 px per attribute (UAVDT-style, paper Table 3)", lambda c: c.precision_score),
        ("auc", "AUC per attribute (VisDrone-style, paper Table 4)", lambda c: c.auc),
    )
    for metric, title, getter in tables:
        cols = [[getter(s.overall) for s in scores]]
        for a in attrs:
            cols.append([getter(p[a][0]) if p[a][0] is not None else None for p in per])
        cells = score_columns(cols)
        headers = ["Tracker", "Overall"] + [f"{a} ({counts[a]})" for a in attrs]
        md.append(f"## {title}\n")
        if not attrs:
            md.append("The dataset reader provides no attribute flags for these sequences.\n")
        md.append(markdown_table(headers, [[n, *c] for n, c in zip(names, cells)]))
        files[f"attributes_{metric}.csv"] = csv_text(
            ["tracker", "Overall", *attrs], [[n, *[col[i] for col in cols]] for i, n in enumerate(names)]
        )
    return md, files


def _target_sizes(scores: Seq[TrackerScore]) -> _Section:
    """P@20, S@0.5 and AUC per target-size slice, frames pooled (``sizes.csv``: every score)."""
    names = [s.tracker for s in scores]
    sz = [size_curves(s) for s in scores]
    labels = [b[0] for b in SIZE_BINS]
    frames_per_bin = {lab: next((x[lab].frames for x in sz if x[lab] is not None), 0) for lab in labels}
    cols = []
    headers = ["Tracker"]
    for lab in labels:
        for key, short in (("precision_score", "P@20"), ("success_rate", "S@0.5"), ("auc", "AUC")):
            cols.append([getattr(x[lab], key) if x[lab] is not None else None for x in sz])
            headers.append(f"{lab} {short}")
    md = [
        "## By target size (sqrt of GT area, per frame, frames pooled)\n",
        "Frames per slice: " + ", ".join(f"{lab} {frames_per_bin[lab]}" for lab in labels) + "\n",
        markdown_table(headers, [[n, *c] for n, c in zip(names, score_columns(cols))]),
    ]
    srows: list[list[Any]] = []
    for n, x in zip(names, sz):
        for lab in labels:
            c = x[lab]
            vals = list(c.scores().values()) if c is not None else [None] * 4
            srows.append([n, lab, c.frames if c is not None else 0, *vals])
    return md, {"sizes.csv": csv_text(["tracker", "size", "frames", "precision", "norm_precision", "success_rate",
                                       "auc"], srows)}


def _per_sequence(scores: Seq[TrackerScore]) -> _Section:
    """``sequences.csv`` (every score of every sequence) and the box-size table per sequence, the
    trackers of one sequence next to each other."""
    qrows: list[list[Any]] = []
    for s in scores:
        for q in s.sequences.values():
            z = q.size
            qrows.append([s.tracker, q.name, q.frames, q.runs, *q.curves.scores().values(), q.fps,
                          *z.scores().values(), *z.counts().values()])
    sequences_csv = csv_text(
        ["tracker", "sequence", "frames", "runs", "precision", "norm_precision", "success_rate", "auc", "fps",
         *SIZE_ERROR_KEYS, *_SIZE_COUNT_KEYS],
        qrows,
    )
    seq_names = list(dict.fromkeys(n for s in scores for n in s.sequences))
    rows = []
    for n in seq_names:
        for s in scores:
            q = s.sequences.get(n)
            if q is not None:
                rows.append([n, s.tracker, *_size_cells(q.size)])
    md = [
        "## Box size per sequence\n",
        "As in the box-size table above; `-`: no usable frame in that sequence (runs averaged).\n",
        markdown_table(["Sequence", "Tracker", *_SIZE_HEADERS, *_SIZE_COUNT_HEADERS], rows),
    ]
    return md, {"sequences.csv": sequences_csv}


def report_tables(scores: Seq[TrackerScore], sequences: Seq[Sequence], dataset: str) -> dict[str, str]:
    """Every table file's text by file name: the CSV files, then ``report.md`` (the sections in order)."""
    sections = (
        _header(scores, sequences, dataset),
        _overall(scores),
        _lost_state(scores),
        _robustness(scores),
        _box_size(scores),
        _attributes(scores, sequences, dataset),
        _target_sizes(scores),
        _per_sequence(scores),
    )
    md: list[str] = []
    files: dict[str, str] = {}
    for lines, csvs in sections:
        md += lines
        files.update(csvs)
    md.append("\nPlots: `success.png`, `precision.png`, `norm_precision.png`.\n")
    files["report.md"] = "\n".join(md)
    return files
