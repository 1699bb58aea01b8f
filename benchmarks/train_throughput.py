"""Training throughput on this machine: pairs per second of the data pipeline and of full steps.

    python benchmarks/train_throughput.py [--data DIR] [--batch 16] [--iterations 12] [--workers 2]

Three numbers, each in training pairs (one reference + one test crop, 8 reference boxes, 16
proposals) per second:

1. ``data``: reading, cropping, augmenting and proposal generation alone, in one process;
2. ``data+backbone``: the same plus the frozen backbone on the batch of crops (what one DataLoader
   worker does on a CPU), in one process;
3. ``train``: complete training steps through ``comet_tracker.train.trainer.train`` (workers,
   backbone, head forward/backward, Adam), measured from the run's own CSV log after a warm-up;
4. ``pool`` (``--pool``, default on): the rate of building a feature pool of the same pairs
   (``[feature_pool]``, backbone features computed once) and of training steps on it, with the ratio
   to 3 measured in the same run.

``--data`` is a ``folder``-format dataset (default: ``../shared/data/train_crops`` when present, else
generated synthetic sequences). The hardware, thread counts and library versions are printed with
the numbers, because throughput means nothing without them.
"""
from __future__ import annotations

import argparse
import csv
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

from comet_tracker.hardware import cpu_model

REPO = Path(__file__).resolve().parents[1]


def _versions() -> str:
    parts = [f"torch {torch.__version__}"]
    try:
        import onnxruntime

        parts.append(f"onnxruntime {onnxruntime.__version__}")
    except ImportError:
        parts.append("onnxruntime not installed")
    import cv2
    import numpy

    parts += [f"opencv {cv2.__version__}", f"numpy {numpy.__version__}", f"python {platform.python_version()}"]
    return ", ".join(parts)


def _dataset_entry(args: argparse.Namespace) -> dict:
    if args.data is not None:
        return {"name": "folder", "key": "bench", "root": str(args.data)}
    return {"name": "synthetic", "options": {"num_sequences": 8, "seed": 0}}


def _timed_run(cfg, out: Path) -> tuple[float, float, float, int]:
    """Train ``cfg`` into ``out``: steady pairs/s (from the CSV, first 2 steps dropped), wall s, CPU s, steps."""
    from comet_tracker.train.trainer import train

    t = time.perf_counter()
    r0, c0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    train(cfg, out, {}, device="cpu")
    r1, c1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter() - t
    cpu = sum(b.ru_utime + b.ru_stime - a.ru_utime - a.ru_stime for a, b in ((r0, r1), (c0, c1)))
    with (out / "train_log.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["phase"] == "train"]
    steady = rows[2:] or rows
    pairs = sum(int(r["pairs"]) for r in steady)
    seconds = sum(int(r["pairs"]) / float(r["pairs_per_s"]) for r in steady)
    return pairs / seconds, wall, cpu, len(steady)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_data = REPO.parent / "shared" / "data" / "train_crops"
    ap.add_argument("--data", type=Path, default=default_data if default_data.is_dir() else None)
    ap.add_argument("--backbone", default="efficientnet_lite0")
    ap.add_argument("--variant", default="comet")
    ap.add_argument("--batch", type=int, default=16, help="global batch size")
    ap.add_argument("--iterations", type=int, default=12, help="training steps (the first 2 are warm-up)")
    ap.add_argument("--pipeline-samples", type=int, default=48)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0, help="main-process torch threads (0: automatic)")
    ap.add_argument("--runtime", default="auto", choices=("auto", "onnx", "torch"))
    ap.add_argument("--output-size", type=int, default=288)
    ap.add_argument("--pool", action=argparse.BooleanOptionalAction, default=True,
                    help="also time training on a feature pool of the same pairs (default: on)")
    args = ap.parse_args(argv)

    from comet_tracker.train.config import load_train_config
    from comet_tracker.train.processing import PairDataset, PairProcessor
    from comet_tracker.train.sampler import TRAIN_STREAM
    from comet_tracker.train.trainer import FeatureCollate, build_pair_sampler, _build_backbone

    raw = {
        "seed": 0,
        "model": {"variant": args.variant, "backbone": args.backbone},
        "data": {"datasets": [_dataset_entry(args)]},
        "processing": {"output_size": args.output_size},
        "schedule": {"epochs": 1, "batch_size": args.batch, "samples_per_epoch": args.batch * args.iterations},
        "checkpoint": {"every_iterations": 0},
        "logging": {"every_iterations": 1, "progress": False, "tensorboard": False},
        "runtime": {"num_workers": args.workers, "num_threads": args.threads, "backbone_runtime": args.runtime},
        "validation": {"samples": 0},
    }
    cfg = load_train_config(data=raw)

    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical cores; {_versions()}")
    print(f"data: {args.data or 'synthetic'}; backbone {args.backbone}, variant {args.variant}, "
          f"crops {args.output_size}px, batch {args.batch}, workers {args.workers}")

    # 1-2: the pipeline in this process, one thread.
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    setup = build_pair_sampler(cfg, {})
    from comet_tracker.train.trainer import _effective_reference_proposals

    n_ref = _effective_reference_proposals(cfg)
    ds = PairDataset(setup.train, PairProcessor(cfg.processing, n_ref), cfg.seed, TRAIN_STREAM)
    n = args.pipeline_samples
    ds[(0, 0)]
    t, c = time.perf_counter(), time.process_time()
    samples = [ds[(0, i)] for i in range(1, n + 1)]
    data_rate, data_cpu = n / (time.perf_counter() - t), (time.process_time() - c) / n
    backbone = _build_backbone(cfg, torch.device("cpu"))
    collate = FeatureCollate(backbone, args.runtime, threads=1, input_size=args.output_size)
    collate(samples[:2])  # builds the ONNX session (export, verification)
    t, c = time.perf_counter(), time.process_time()
    for i in range(0, n, args.batch):
        collate([ds[(1, j)] for j in range(i, min(n, i + args.batch))])
    feat_rate, feat_cpu = n / (time.perf_counter() - t), (time.process_time() - c) / n
    backend = getattr(collate._fn, "backend", "torch")
    torch.set_num_threads(threads_before)
    print(f"data pipeline alone (1 process, 1 thread):         {data_rate:7.1f} pairs/s   {1000 * data_cpu:6.1f} CPU-ms/pair")
    print(f"data + backbone ({backend}, 1 process, 1 thread):  {feat_rate:7.1f} pairs/s   {1000 * feat_cpu:6.1f} CPU-ms/pair")

    # 3: full training steps; 4: the same steps on a feature pool of the same pairs.
    total_pairs = args.batch * args.iterations
    with tempfile.TemporaryDirectory(prefix="comet-train-bench-") as tmp:
        rate, wall, cpu, steps = _timed_run(cfg, Path(tmp) / "run")
        print(f"full training steps ({args.workers} workers, main threads {args.threads or 'auto'}): "
              f"{rate:7.1f} pairs/s over {steps} steps after warm-up; whole run {wall:.0f} s, "
              f"{1000 * cpu / total_pairs:.0f} CPU-ms/pair in all processes incl. start-up")
        if args.pool:
            from comet_tracker.config import replace
            from comet_tracker.train.feature_pool import FeaturePool

            pooled = replace(cfg, feature_pool=replace(cfg.feature_pool, pairs=total_pairs))
            p_rate, p_wall, _, p_steps = _timed_run(pooled, Path(tmp) / "pooled")
            pool = FeaturePool(Path(tmp) / "pooled" / "feature_pool" / "train")
            build = float(pool.manifest["build_seconds"])
            print(f"feature pool build ({args.workers} workers): {total_pairs / build:7.1f} pairs/s "
                  f"({pool.nbytes() / total_pairs / 1e3:.0f} kB per pair on disk, {pool.manifest['dtype']})")
            print(f"training steps on the pool (main threads auto):  {p_rate:7.1f} pairs/s over {p_steps} steps "
                  f"after warm-up = {p_rate / rate:.2f}x the full steps of this run")
    print(f"load average during the run: {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"(other processes share these cores; wall-clock rates drop accordingly)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
