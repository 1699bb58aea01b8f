"""The frozen backbone in training: a DataLoader ``collate_fn`` that turns crops into features, and workers.

On a CPU the backbone runs where batches are assembled (``runtime.backbone_in_workers``): each
DataLoader worker owns one ONNX Runtime session (or the eager torch module) with one thread, so the
workers extract features while the main process trains the head.
"""
from __future__ import annotations

import random
import signal
from typing import Any, Callable, Optional

import numpy as np
import torch
from torch import Tensor, nn

__all__ = ["FeatureCollate", "make_feature_fn", "layout", "worker_init"]


class FeatureCollate:
    """DataLoader ``collate_fn``: stacks samples and, with a backbone, replaces the crops by features.

    It runs where the batch is assembled: in a DataLoader worker when there are workers. The
    backbone (ONNX Runtime session or torch module) is created lazily in that process, so every
    worker owns its own session. Reference and test crops go through the backbone in one call.
    """

    def __init__(
        self,
        backbone: Optional[nn.Module],
        runtime: str = "auto",
        threads: int = 1,
        input_size: int = 288,
        channels_last: bool = False,
    ) -> None:
        self.backbone = backbone
        self.runtime = runtime
        self.threads = max(1, int(threads))
        self.input_size = int(input_size)
        self.channels_last = channels_last
        self._fn: Optional[Callable[[Tensor], dict[str, Tensor]]] = None

    def _features_fn(self) -> Callable[[Tensor], dict[str, Tensor]]:
        if self._fn is None:
            assert self.backbone is not None
            self._fn = make_feature_fn(self.backbone, self.runtime, self.threads, self.input_size)
        return self._fn

    def __call__(self, samples: list[dict[str, Tensor]]) -> dict[str, Any]:
        batch: dict[str, Any] = {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
        if self.backbone is not None:
            n = len(samples)
            feats = self._features_fn()(torch.cat([batch.pop("ref_image"), batch.pop("test_image")]))
            batch["ref_feats"] = {k: layout(v[:n], self.channels_last) for k, v in feats.items()}
            batch["test_feats"] = {k: layout(v[n:], self.channels_last) for k, v in feats.items()}
        return batch

    def __getstate__(self) -> dict[str, Any]:  # sessions never cross process boundaries
        state = dict(self.__dict__)
        state["_fn"] = None
        return state


def layout(t: Tensor, channels_last: bool) -> Tensor:
    return t.contiguous(memory_format=torch.channels_last) if channels_last else t


def make_feature_fn(backbone: nn.Module, runtime: str, threads: int, input_size: int) -> Callable[[Tensor], dict[str, Tensor]]:
    """A function images -> backbone features, without autograd history.

    ``runtime`` ``"onnx"`` / ``"auto"`` use :class:`~comet_tracker.models.backbone_runtime.BackboneRunner`
    on a CPU backbone (``"auto"`` falls back to torch when ONNX Runtime is unavailable); otherwise the
    torch module runs under ``no_grad`` (not ``inference_mode``: its outputs feed the trained head,
    and inference tensors cannot be saved for backward).
    """
    device = next(backbone.parameters()).device
    if runtime in ("auto", "onnx") and device.type == "cpu":
        from ..models.backbone_runtime import BackboneRunner

        runner = BackboneRunner(backbone, backend=runtime, threads=threads, input_size=input_size)  # type: ignore[arg-type]
        if runner.backend == "onnx":
            return runner
    elif runtime == "onnx":
        raise ValueError(f"runtime.backbone_runtime = 'onnx' runs on the CPU only, but the device is {device}")

    def torch_features(images: Tensor) -> dict[str, Tensor]:
        with torch.no_grad():
            return backbone(images.to(device, non_blocking=True))

    return torch_features


def worker_init(worker_id: int) -> None:
    # Each worker is one core's worth of work: no nested thread pools (the sample stream itself does
    # not depend on these seeds; they only fix any stray use of the global generators).
    torch.set_num_threads(1)
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:  # pragma: no cover
        pass
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)
    # Ctrl-C reaches the whole process group; the main process decides when to stop (after a
    # checkpoint), so workers must not die under it mid-batch.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
