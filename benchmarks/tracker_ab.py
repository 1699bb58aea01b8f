"""Interleaved A/B timing of tracker settings: is a change faster, by how much, on a noisy machine?

    python benchmarks/tracker_ab.py --real ../shared/data/real --rounds 3 \\
        base filter_update_delay=1 "box_refinement_iter=3,train_skipping=20"

Each positional argument is one variant: ``base`` (the model's own settings) or comma-separated
``KEY=VALUE`` TrackerConfig overrides (TOML values, as ``--set``). Frames are decoded once, up front,
so only ``track()`` is timed. Every round runs every variant on every sequence, alternating the
variant order between rounds, so slow spells of a shared machine hit all variants alike; the
figure to compare is the **ratio** to the first variant, taken per (round, sequence) and reported
as its median -- wall-clock means of separate runs on a shared 2-core VM were seen to swing by 30 %.
Process CPU per frame (all threads) is printed too: it is far less sensitive to other load.

Without ``--real`` a generated 1280x720 small-target clip is used (``comet-tracker bench``'s).
``--perturb KIND=VALUE`` (repeatable, with ``--real``) times the sequences as ``comet-tracker eval
--perturb`` makes them, e.g. ``out_of_view=80``: a target that is gone for most of the clip, which
is where the re-detection's cost (and ``redetect_backoff_after``) shows.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from comet_tracker.config import parse_overrides
from comet_tracker.data.sequence import read_image
from comet_tracker.eval.speed import folder_sources, load_bench_tracker, synthetic_sources
from comet_tracker.hardware import cpu_model


def parse_variant(text: str, model: str) -> tuple[str, dict]:
    """``base`` -> (model, {}); ``"a=1,b=x"`` -> (model, {"a": 1, "b": "x"}) (TOML values); a
    ``model=...`` item replaces the model instead of overriding a setting."""
    if text == "base":
        return model, {}
    overrides = dict(parse_overrides([t for t in text.split(",") if t.strip()]))
    return str(overrides.pop("model", model)), overrides


def _perturbed(root: Path, frames: int, perturb: list[str]) -> list[tuple[list[np.ndarray], np.ndarray]]:
    """The first ``frames + 1`` frames and the first box of every sequence of the folder dataset
    ``root``, perturbed as ``comet-tracker eval --perturb`` does."""
    from comet_tracker.data import load_dataset
    from comet_tracker.eval.perturb import parse_perturbations, perturb_sequence

    kinds = parse_perturbations(perturb, "--perturb")
    out = []
    for seq in load_dataset("folder", str(root)):
        try:
            seq = perturb_sequence(seq, kinds)
        except ValueError as e:  # e.g. a sequence too short for the occlusion asked for
            print(f"skipped: {e}", file=sys.stderr)
            continue
        out.append(([seq.frame(i) for i in range(min(len(seq), frames + 1))], seq.init_box))
    if not out:
        raise SystemExit(f"no sequence of {root} can take --perturb {' '.join(perturb)}")
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("variants", nargs="+", help="'base' or KEY=VALUE[,KEY=VALUE...]; the first is the reference")
    ap.add_argument("--model", default="comet-lite0")
    ap.add_argument("--real", type=Path, help="a folder dataset (default: one generated clip)")
    ap.add_argument("--frames", type=int, default=200, help="frames per sequence (after the first)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--perturb", action="append", default=[], metavar="KIND=VALUE",
                    help="perturb the --real sequences as eval --perturb does (repeatable)")
    args = ap.parse_args(argv)
    if args.perturb and not args.real:
        ap.error("--perturb needs --real")
    variants = [parse_variant(v, args.model) for v in args.variants]
    with tempfile.TemporaryDirectory() as tmp:
        sources = folder_sources(args.real, args.frames, "--real") if args.real else synthetic_sources(Path(tmp), args.frames)
        data = ([([read_image(p) for p in s.paths], s.init_box) for s in sources] if not args.perturb
                else _perturbed(args.real, args.frames, args.perturb))
        loaded = [load_bench_tracker(m, "cpu", Path(tmp), **v) for m, v in variants]
        trackers, note = [t for t, _, _ in loaded], loaded[0][1]
        wall = np.zeros((args.rounds, len(data), len(variants)))
        cpu = np.zeros_like(wall)
        for r in range(args.rounds):
            order = range(len(variants)) if r % 2 == 0 else reversed(range(len(variants)))
            for i in order:
                tr = trackers[i]
                for si, (frames, box) in enumerate(data):
                    tr.initialize(frames[0], box)
                    t, c = time.perf_counter(), time.process_time()
                    for f in frames[1:]:
                        tr.track(f)
                    wall[r, si, i] = 1000.0 * (time.perf_counter() - t) / (len(frames) - 1)
                    cpu[r, si, i] = 1000.0 * (time.process_time() - c) / (len(frames) - 1)
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)
        for tr in trackers:
            tr.close()
    n_frames = sum(len(f) - 1 for f, _ in data)
    label = f" perturbed {', '.join(args.perturb)}," if args.perturb else ""
    print(f"{cpu_model()}; {len(data)} sequence(s),{label} {n_frames} frames each round, {args.rounds} rounds; {note}")
    ratio = wall / wall[..., :1]
    for i, text in enumerate(args.variants):
        ms = float(wall[..., i].mean())
        print(
            f"  {text:48s} {ms:6.1f} ms/frame ({1000.0 / ms:5.1f} fps), CPU {cpu[..., i].mean():6.1f} ms/frame; "
            f"wall ratio to {args.variants[0]}: median {statistics.median(ratio[..., i].ravel()):.3f} "
            f"[{ratio[..., i].min():.3f}, {ratio[..., i].max():.3f}]"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
