"""Head quality on held-out real frames: IoU ranking, calibration and Algorithm 2, independent of tracking runs.

    python benchmarks/iou_calibration.py --model comet-lite0 --model atom-lite0 \\
        --data ../shared/data/train_crops --frames-per-sequence 10 --boxes 32 --json out.json

``--model`` (repeatable): a zoo name, a head checkpoint (``.safetensors``), a checkpoint folder
(``.../step_00000200``) or a training run folder (its newest checkpoint), or ``PRESET+HEAD``
(``comet-lite0+runs/ft``: that head under the zoo preset's tracker settings, to compare heads). ``--data``: a ``folder``
dataset; with ``train_crops`` (the default when ``../shared/data`` exists) the default sequences are
the five held out for model selection (``comet_tracker.eval.calibration.HELD_OUT_SEQUENCES``).
Full-frame sets such as ``../shared/data/real`` work as well (then all sequences by default).

Per sequence the tracker is initialised on the first visible frame (the head's modulation is the
tracker's own), then for evenly spaced later frames the search crop is cut at the tracker's scale
for the true target size around the GT centre (plus a small random shift), ``--boxes`` candidates
are jittered around the GT, and the head's predicted IoU is compared with the true one; Algorithm 2
(``refine_boxes`` with the model's ``TrackerConfig``) is run from every candidate. See
``comet_tracker/eval/calibration.py`` for the protocol and the metric definitions. Deterministic for
a given ``--seed``; every model sees the same crops and boxes, cut and refined with its own
``TrackerConfig`` (a zoo preset's crop and steps, a bare checkpoint's paper defaults: the benchmark
warns where the models' settings differ, so that ``--set`` can put them under one tracker). ``--size-transfer`` adds Algorithm 2's
size response (``comet_tracker/eval/size_transfer.py``): from boxes scaled x0.4 ... x2.5 in area
around the GT, with the crop cut for that box as the tracker cuts it, the size the refinement returns;
its ``bias`` (one frame from a perfect box) and ``gain`` (share of a start error removed per frame)
tell a head that prefers small boxes from one whose size lags.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("COMET_SHARED", REPO.parent / "shared")) / "data"
DEFAULT_DATA = SHARED_DATA / "train_crops"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", action="append", default=None, help="zoo name, head .safetensors, checkpoint or run folder (repeatable; default comet-lite0)")
    ap.add_argument("--data", type=Path, default=None, help=f"folder dataset (default {DEFAULT_DATA})")
    ap.add_argument("--sequences", nargs="+", default=None, help="sequence names (default: the held-out five on train_crops, else all)")
    ap.add_argument("--frames-per-sequence", type=int, default=10, help="test frames per sequence (evenly spaced visible frames)")
    ap.add_argument("--boxes", type=int, default=32, help="jittered candidate boxes per frame")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--center-shift", type=float, default=0.25, help="max crop-centre shift per axis, in target sizes sqrt(w*h)")
    ap.add_argument("--jitter", choices=("lognormal", "proposals"), default="lognormal", help="candidate-box generator")
    ap.add_argument("--no-refine", action="store_true", help="skip Algorithm 2 (only ranking / calibration)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="TrackerConfig override (repeatable)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the backbone's ONNX Runtime threads follow)")
    ap.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the results as JSON")
    ap.add_argument("--per-frame", action="store_true", help="include per-frame figures in the JSON")
    ap.add_argument("--size-transfer", action="store_true",
                    help="also measure Algorithm 2's size response (comet_tracker/eval/size_transfer.py): the size "
                         "bias of one frame from a perfect box and the share of a start error removed per frame")
    args = ap.parse_args(argv)

    import torch

    from comet_tracker.config import describe_differences, parse_overrides
    from comet_tracker.data import load_dataset
    from comet_tracker.eval.calibration import (
        HELD_OUT_SEQUENCES,
        CalibrationConfig,
        CalibrationError,
        calibrate_model,
        config_to_dict,
        format_table,
        load_model,
        result_to_dict,
    )
    from comet_tracker.eval.size_transfer import format_transfer, size_transfer, summarize_transfer
    from comet_tracker.hardware import cpu_model

    t_start = time.perf_counter()
    try:
        if args.threads < 1:
            raise CalibrationError(f"--threads: expected >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
        config = CalibrationConfig(
            frames_per_sequence=args.frames_per_sequence,
            boxes=args.boxes,
            seed=args.seed,
            center_shift=args.center_shift,
            jitter=args.jitter,
            refine=not args.no_refine,
        )
        overrides = dict(parse_overrides(args.overrides))
        data = args.data if args.data is not None else DEFAULT_DATA
        if args.data is None and not data.is_dir():
            raise CalibrationError(f"--data: no default dataset at {data}; pass --data DIR (a folder dataset)")
        sequences = args.sequences
        if sequences is None and data.resolve().name == "train_crops":
            sequences = list(HELD_OUT_SEQUENCES)
        try:
            seqs = load_dataset("folder", data, sequences=sequences)
        except (ValueError, FileNotFoundError, OSError) as exc:
            raise CalibrationError(f"--data {data}: {exc}") from None
        if not seqs:
            raise CalibrationError(f"--data {data}: no sequences")
        models = [load_model(m, **overrides) for m in (args.model or ["comet-lite0"])]
        results, transfers = [], []
        log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
        # each model cuts its crops and runs Algorithm 2 with its own TrackerConfig: a zoo preset against
        # a bare checkpoint would compare trackers, not heads, so say where they differ
        differ = [f"{label}: {line}" for label, tracker in models[1:] for line in describe_differences(
            models[0][1].config, tracker.config, skip=lambda path: path.startswith("runtime"))]
        if differ:
            log(f"iou_calibration: warning: the models' tracker settings differ from {models[0][0]}'s (pass "
                "--set to compare heads under one tracker):\n  " + "\n  ".join(differ))
        for spec, (label, tracker) in zip(args.model or ["comet-lite0"], models):
            try:
                results.append(calibrate_model(tracker, seqs, config, label=label, spec=spec, progress=log))
                if args.size_transfer:
                    transfers.append(size_transfer(tracker, seqs, frames_per_sequence=args.frames_per_sequence,
                                                   seed=args.seed, center_shift=args.center_shift, label=label,
                                                   progress=log))
            finally:
                tracker.close()
    except (CalibrationError, ValueError, FileNotFoundError, OSError) as exc:
        print(f"iou_calibration: error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t_start
    n_frames = sum(len(s.frames) for s in results[0].sequences)
    print(
        f"{cpu_model()}; torch threads {torch.get_num_threads()}; data {data}; {len(seqs)} sequence(s), "
        f"{n_frames} test frames x {config.boxes} boxes per model; seed {config.seed}, jitter {config.jitter}, "
        f"centre shift {config.center_shift}; wall {wall:.1f} s"
    )
    print(format_table(results))
    if transfers:
        print()
        print(format_transfer(transfers))
    if args.json is not None:
        out = {
            "cpu": cpu_model(),
            "torch_threads": torch.get_num_threads(),
            "data": str(data),
            "sequences": [s.name for s in seqs],
            "config": config_to_dict(config),
            "overrides": overrides,
            "wall_seconds": wall,
            "command": ["python", "benchmarks/iou_calibration.py", *argv],
            "models": [result_to_dict(r, per_frame=args.per_frame) for r in results],
        }
        if transfers:
            out["size_transfer"] = [
                {"label": t.label, "overall": summarize_transfer(t.starts, t.outputs),
                 "sequences": {n: summarize_transfer(t.starts, o) for n, o in t.by_sequence.items()}}
                for t in transfers
            ]
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
