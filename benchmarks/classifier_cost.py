"""CPU cost of the online classifier's filter update (ATOM's conjugate gradient on the sample memory),
as the tracker runs it, at several memory fills.

The tracker initialises ``comet-lite0`` on a generated 1280x720 clip; its sample memory is then filled
to each size with the first frame's samples, slightly perturbed, and ``OnlineClassifier.train`` runs
``CG_iter`` iterations on it. The solver's work is two Fourier-domain products per iteration with
every stored spectrum (``track/spectral.py``), so the cost grows with the memory. The two ways of
writing that batched product in torch are timed beside it, on the same spectra: the column form
``bmm(X, q[..., None])`` and the row form ``bmm(q[:, None], X^T)`` that the correlator uses.

    python benchmarks/classifier_cost.py [--rounds 5] [--calls 20]
"""
from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch

from _common import thread_cpu_ms
from comet_tracker.data.synthetic import SynthConfig, make_sequence
from comet_tracker.hardware import cpu_model
from comet_tracker.track.tracker import load_tracker


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=20, help="updates timed per memory fill and round")
    ap.add_argument("--model", default="comet-lite0")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)  # the tracker runs the update on its small-op thread
    seq = make_sequence(SynthConfig(width=1280, height=720), seed=0, frames=2)
    tracker = load_tracker(args.model, overlap_stages=False)
    tracker.initialize(seq.loader(0), seq.boxes[0])
    clf = tracker.state.classifier
    cfg = tracker.config
    gen = torch.Generator().manual_seed(0)
    first = clf.mem_spectra[:, : clf.num_stored].clone()
    print(f"{cpu_model()}; thread CPU ms, median of {args.rounds} rounds; {args.model}: CG_iter = {cfg.CG_iter}, "
          f"spectra (bins, memory, channels) = {tuple(clf.mem_spectra.shape)}")
    print("  memory   train(CG_iter)   column-form product   row-form product (used)")
    for fill in (50, 120, 250):
        fill = min(fill, clf.memory_size)
        reps = -(-fill // first.shape[1])
        noise = torch.randn(first.shape[0], reps * first.shape[1], first.shape[2], generator=gen) * 0.05
        spectra = first.repeat(1, reps, 1)[:, :fill] * (1 + noise[:, :fill])
        clf.mem_spectra[:, :fill] = spectra
        clf.mem_labels[:fill] = clf.mem_labels[0]
        clf.mem_weights[:fill] = 1.0 / fill
        clf.num_stored = fill
        X = clf.mem_spectra[:, :fill]
        q = torch.randn(X.shape[0], X.shape[2], dtype=X.dtype, generator=gen)
        ms: dict[str, list[float]] = {"train": [], "column": [], "row": []}
        for _ in range(args.rounds):
            ms["train"].append(thread_cpu_ms(lambda: clf.train(cfg.CG_iter), args.calls))
            ms["column"].append(thread_cpu_ms(lambda: torch.bmm(X, q.unsqueeze(-1)), args.calls))
            ms["row"].append(thread_cpu_ms(lambda: torch.bmm(q.unsqueeze(1), X.transpose(1, 2)), args.calls))
        assert np.isfinite(clf.training_loss())
        print(f"  {fill:6d}   {statistics.median(ms['train']):14.2f}   {statistics.median(ms['column']):19.3f}"
              f"   {statistics.median(ms['row']):16.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
