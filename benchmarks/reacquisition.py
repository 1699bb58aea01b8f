"""Re-acquisition after occlusion and out-of-view episodes, from ``eval --perturb`` results.

    python benchmarks/reacquisition.py --results RESULTS --root DATASET [--dataset folder] [--within 30]

For every ``<tracker>@...occlusion=N...`` or ``@...out_of_view=N...`` folder under ``RESULTS`` (made by
``comet-tracker eval --perturb``), the perturbed ground truth is rebuilt exactly as ``eval`` made it
(``eval/perturb.py``; each sequence has one episode, recorded in its ``perturbed_frames``), and for
every run of every sequence:

* **re-acquired**: within ``--within`` frames after the target is visible again, some frame's box
  overlaps it with IoU >= ``--iou`` (0.3);
* **false re-acquisition**: from the episode's start until the re-acquisition (or the end of the
  window), the tracker says ``tracked`` for at least 3 consecutive frames on a box with IoU < 0.1 to
  the target's true box (which an occlusion keeps, and out-of-view puts outside the frame): it has
  latched onto something else and says it is sure;
* the tracker's ``lost`` state during the episode: the share of hidden frames it called ``lost``.

Prints one line per folder: episodes, re-acquired share, false re-acquisitions, frames to re-acquire
(median), and the lost share while hidden.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, required=True)
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--dataset", default="folder")
    ap.add_argument("--dataset-option", action="append", default=[], metavar="KEY=VALUE",
                    help="a reader option, as given to eval (e.g. canvas=true)")
    ap.add_argument("--within", type=int, default=30)
    ap.add_argument("--iou", type=float, default=0.3)
    ap.add_argument("--plot", type=Path, default=None,
                    help="also plot IoU per frame of SEQUENCE for every matching folder (PNG)")
    ap.add_argument("--sequence", default=None, help="the sequence to plot (default: the first)")
    ap.add_argument("--per-sequence", action="store_true", help="also print every episode's outcome")
    args = ap.parse_args(argv)

    from comet_tracker.data import load_dataset
    from comet_tracker.eval.identity import read_settings
    from comet_tracker.eval.report import sequences_for_results
    from comet_tracker.eval.results import find_results, read_boxes, read_states, state_path
    from comet_tracker.geometry import box_iou

    from comet_tracker.config import parse_overrides

    clean = load_dataset(args.dataset, args.root, **dict(parse_overrides(args.dataset_option)))
    rows = []
    for folder in sorted(p for p in args.results.iterdir() if p.is_dir() and "@" in p.name):
        label = (read_settings(folder) or {}).get("perturbations") or ""
        kinds = [k for k in ("occlusion", "out_of_view") if k in label]
        if not kinds:
            continue
        seqs = sequences_for_results(folder, clean)
        episodes = reacquired = false = 0
        delays, lost_share = [], []
        for seq in seqs:
            for run in find_results(folder, seq.name):
                boxes = read_boxes(run.boxes)
                sp = state_path(run.boxes)
                states = read_states(sp)[0] if sp.is_file() else ["tracked"] * len(boxes)
                for kind in kinds:
                    start, stop = seq.extra["perturbed_frames"][kind]
                    episodes += 1
                    end = min(len(seq), stop + args.within)
                    iou = np.zeros(len(seq))
                    ok = np.isfinite(seq.boxes).all(axis=1)
                    iou[ok] = box_iou(boxes[ok], seq.boxes[ok])
                    hit = [t for t in range(stop, end) if seq.visible[t] and iou[t] >= args.iou]
                    if hit:
                        reacquired += 1
                        delays.append(hit[0] - stop)
                    last = hit[0] if hit else end
                    run_len = 0
                    was_false = False
                    for t in range(start, last):
                        bad = states[t] == "tracked" and iou[t] < 0.1
                        run_len = run_len + 1 if bad else 0
                        if run_len >= 3:
                            false += 1
                            was_false = True
                            break
                    hidden = [t for t in range(start, stop) if not seq.visible[t]]
                    if hidden:
                        lost_share.append(np.mean([states[t] == "lost" for t in hidden]))
                    if args.per_sequence:
                        print(f"  {folder.name} {seq.name} run {run.run}: frames {start}-{stop}, "
                              f"{'re-acquired after ' + str(hit[0] - stop) if hit else 'not re-acquired'}"
                              f"{', FALSE re-acquisition' if was_false else ''}, "
                              f"lost on {np.mean([states[t] == 'lost' for t in hidden]) if hidden else float('nan'):.0%} of the hidden frames")
        if episodes:
            rows.append((folder.name, episodes, reacquired / episodes, false / episodes,
                         float(np.median(delays)) if delays else float("nan"), float(np.mean(lost_share)) if lost_share else float("nan")))
    if args.plot is not None:
        _plot(args, clean, rows)
    print(f"results {args.results}, root {args.root}; re-acquired = IoU >= {args.iou} within {args.within} frames of the return")
    print("tracker | episodes | re-acquired | false re-acquisitions | frames to re-acquire (median) | hidden frames called lost")
    for name, n, r, f, d, ls in rows:
        print(f"{name} | {n} | {100 * r:.0f} % | {100 * f:.0f} % | {d:.0f} | {100 * ls:.0f} %")
    return 0


def _plot(args: argparse.Namespace, clean: list, rows: list) -> None:
    """IoU per frame (run 1) of one sequence in every folder of ``rows``, the episode shaded."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from comet_tracker.eval.report import sequences_for_results
    from comet_tracker.eval.results import find_results, read_boxes, read_states, state_path
    from comet_tracker.files import atomic_open
    from comet_tracker.geometry import box_iou

    fig = Figure(figsize=(8, 3.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    shaded = False
    for name, *_ in rows:
        folder = args.results / name
        seqs = sequences_for_results(folder, clean)
        seq = next((s for s in seqs if s.name == args.sequence), seqs[0])
        runs = find_results(folder, seq.name)
        if not runs:
            continue
        boxes = read_boxes(runs[0].boxes)
        ok = np.isfinite(seq.boxes).all(axis=1)
        iou = np.full(len(seq), np.nan)
        iou[ok] = box_iou(boxes[ok], seq.boxes[ok])
        line, = ax.plot(np.arange(len(seq)), iou, label=name, lw=1.2)
        sp = state_path(runs[0].boxes)
        if sp.is_file():
            states = read_states(sp)[0]
            lost = [t for t, st in enumerate(states) if st == "lost"]
            ax.plot(lost, np.full(len(lost), -0.04), "|", color=line.get_color(), ms=6)
        if not shaded:
            for kind, (a, b) in seq.extra.get("perturbed_frames", {}).items():
                ax.axvspan(a, b, color="0.85", lw=0, label=f"{kind} (target hidden)")
            shaded = True
        ax.set_title(f"{seq.name}: IoU per frame (ticks below 0: frames reported lost)")
    ax.set_xlabel("frame")
    ax.set_ylabel("IoU with the target")
    ax.set_ylim(-0.08, 1.0)
    ax.legend(fontsize=7, loc="lower left")
    with atomic_open(args.plot, "wb") as fh:
        fig.savefig(fh, format="png", dpi=130, bbox_inches="tight")
    print(f"wrote {args.plot}")


if __name__ == "__main__":
    sys.exit(main())
