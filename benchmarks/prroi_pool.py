"""PrRoIPool speed: forward and forward+backward at COMET's training and tracking shapes.

Training: 64 image pairs x 16 proposals = 1024 rois on 256 x 36 x 36 stride-8 maps, 5x5 bins, with
gradients w.r.t. features (the head trains through the pooling). Tracking: 10 proposals on one map,
with gradients w.r.t. the rois (IoU-guided box refinement). Prints milliseconds per call.

    python benchmarks/prroi_pool.py [--threads 2] [--repeats 5] [--device cpu]
"""
from __future__ import annotations

import argparse

import torch
from _common import time_ms

from comet_tracker.ops import prroi_pool2d, prroi_pool2d_grouped
from comet_tracker.hardware import cpu_model


def _random_boxes(gen: torch.Generator, shape: tuple[int, ...], crop: float, device: torch.device) -> torch.Tensor:
    """xyxy boxes around the crop centre with sizes typical of ATOM/COMET proposals (crop / 5 +- jitter)."""
    c = crop / 2 + crop / 8 * torch.randn(*shape, 2, generator=gen)
    wh = (crop / 5) * torch.exp(0.4 * torch.randn(*shape, 2, generator=gen))
    return torch.cat([c - wh / 2, c + wh / 2], dim=-1).to(device)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    gen = torch.Generator().manual_seed(0)
    print(f"PrRoIPool benchmark | torch {torch.__version__} | {cpu_model()} | threads {torch.get_num_threads()} | device {device}")

    # Training shape: grouped path (what the network calls) and the contract path on the same rois.
    B, n, C, H, W, bins, stride = 64, 16, 256, 36, 36, 5, 8
    feats = torch.randn(B, C, H, W, generator=gen).to(device)
    boxes = _random_boxes(gen, (B, n), H * stride, device)
    rois = torch.cat([torch.arange(B, device=device).repeat_interleave(n)[:, None].float(), boxes.reshape(-1, 4)], 1)
    feats_g = feats.clone().requires_grad_(True)

    def fwd_grouped():
        with torch.no_grad():
            prroi_pool2d_grouped(feats, boxes, bins, 1 / stride)

    def fwd_bwd_grouped():
        prroi_pool2d_grouped(feats_g, boxes, bins, 1 / stride).square().sum().backward()
        feats_g.grad = None

    def fwd_contract():
        with torch.no_grad():
            prroi_pool2d(feats, rois, bins, 1 / stride)

    def fwd_bwd_contract():
        prroi_pool2d(feats_g, rois, bins, 1 / stride).square().sum().backward()
        feats_g.grad = None

    label = f"training  {B * n} rois, {B} images, {C}x{H}x{W}, {bins}x{bins} bins"
    for name, fn in [
        ("grouped  forward         ", fwd_grouped),
        ("grouped  forward+backward", fwd_bwd_grouped),
        ("(K,5)    forward         ", fwd_contract),
        ("(K,5)    forward+backward", fwd_bwd_contract),
    ]:
        med, best = time_ms(fn, args.repeats, warmup=1, device=device)  # warm-up: allocator, kernels
        print(f"{label} | {name} | median {med:8.2f} ms | min {best:8.2f} ms")

    # Tracking shape: 10 proposals on one stride-8 map; backward w.r.t. the boxes (refinement step).
    n_t = 10
    feats_t = torch.randn(1, C, H, W, generator=gen).to(device)
    rois_t = torch.cat([torch.zeros(n_t, 1), _random_boxes(gen, (n_t,), H * stride, torch.device("cpu"))], 1).to(device)

    def fwd_track():
        with torch.no_grad():
            prroi_pool2d(feats_t, rois_t, bins, 1 / stride)

    def fwd_bwd_track():
        r = rois_t.clone().requires_grad_(True)
        prroi_pool2d(feats_t, r, bins, 1 / stride).sum().backward()

    label = f"tracking  {n_t} rois, 1 image, {C}x{H}x{W}, {bins}x{bins} bins"
    for name, fn in [("(K,5)    forward         ", fwd_track), ("(K,5)    forward+backward", fwd_bwd_track)]:
        med, best = time_ms(fn, max(args.repeats, 20), warmup=1, device=device)
        print(f"{label} | {name} | median {med:8.2f} ms | min {best:8.2f} ms")


if __name__ == "__main__":
    main()
