"""The head's per-frame test stream (``CometNet.test_features``) run by ONNX Runtime.

Tracking runs the test stream -- MSAF and BAM for COMET, four conv blocks for ATOM -- once per frame
on the search crop's ``block3`` / ``block4`` maps: about forty small convolutions, BatchNorms and
activations, bound by per-op overhead in eager PyTorch. ONNX Runtime fuses each conv with its
BatchNorm and activation and runs the same stream faster (``comet-tracker bench --set
head_backend=torch`` against the default shows by how much on your machine), with outputs equal to
eager torch to ~1e-6 relative. :class:`TestFeatureRunner` does this behind the method's own call:

* ``runner(test_feats)`` takes the same ``{"block3", "block4"}`` dict and returns what
  ``net.test_features`` returns (a tensor, or ATOM's pair), on the input's device;
* the stream is exported in memory once per input size (optionally cached on disk next to the
  backbone exports, keyed by a hash of the head's weights), and every new session is checked
  against eager torch on a random probe: outputs must agree within ``tolerance`` (1e-5) of their
  magnitude, else ``"auto"`` falls back to torch with a warning and ``"onnx"`` raises.

The head must be frozen (eval mode, weights not changing): the export is a snapshot of its weights.
"""
from __future__ import annotations

import io
import logging
import os
import warnings
from pathlib import Path
from typing import Any, Literal, Mapping, Union

import numpy as np
import torch
from torch import Tensor, nn

from .backbone_runtime import (
    SessionCache,
    cached_export,
    default_cache_dir,
    make_session,
    onnxruntime_available,
    weights_digest,
)

__all__ = ["TestFeatureRunner", "export_test_features_onnx"]

log = logging.getLogger(__name__)

Backend = Literal["auto", "onnx", "torch"]
_OPSET = 17
_FORMAT_VERSION = "1"
Shapes = tuple[int, tuple[int, int], tuple[int, int]]  # batch, block3 (h, w), block4 (h, w)


class _TestStream(nn.Module):
    """``net.test_features`` with positional tensor inputs and tuple outputs, for the exporter."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, block3: Tensor, block4: Tensor) -> tuple[Tensor, ...]:
        out = self.net.test_features({"block3": block3, "block4": block4})
        return tuple(out) if isinstance(out, (tuple, list)) else (out,)


def _probe(net: Any, shapes: Shapes, seed: int = 0) -> tuple[Tensor, Tensor]:
    """Random non-negative maps shaped like backbone features (post-activation, O(1) values)."""
    gen = torch.Generator().manual_seed(seed)
    c3, c4 = net.in_channels
    ref = next(net.parameters())
    batch, hw3, hw4 = shapes
    b3 = torch.rand(batch, c3, *hw3, generator=gen).to(ref.device, ref.dtype) * 2.0
    b4 = torch.rand(batch, c4, *hw4, generator=gen).to(ref.device, ref.dtype) * 2.0
    return b3, b4


def export_test_features_onnx(net: nn.Module, shapes: Shapes) -> bytes:
    """Serialised ONNX graph of ``net.test_features`` for inputs of ``shapes = (batch, block3 hw, block4 hw)``.

    All sizes are fixed (the MSAF average pool builds its kernel from the channel count, which the
    exporter cannot do for symbolic shapes); outputs are ``out0`` (and ``out1`` for ATOM). In memory only.
    """
    if net.training:
        raise ValueError("net: export the test stream in eval mode (BatchNorm running statistics)")
    graph = _TestStream(net).eval()
    b3, b4 = _probe(net, shapes)
    n_out = len(graph(b3, b4))
    outs = [f"out{i}" for i in range(n_out)]
    buf = io.BytesIO()
    with warnings.catch_warnings():
        # the legacy exporter's deprecation notice and the shape checks recorded as constants (sizes are fixed per export)
        warnings.simplefilter("ignore")
        torch.onnx.export(
            graph, (b3, b4), buf, dynamo=False, input_names=["block3", "block4"], output_names=outs,
            opset_version=_OPSET, do_constant_folding=True,
        )  # fmt: skip
    return buf.getvalue()


class TestFeatureRunner:
    """Run ``net.test_features`` with ONNX Runtime (or torch), with the method's own call signature.

    Args:
        net: a frozen :class:`~comet_tracker.models.CometNet` (any variant) in eval mode.
        backend: ``"auto"`` (ONNX Runtime when it works and matches torch, else torch with a
            warning), ``"onnx"`` (ONNX Runtime or an error) or ``"torch"``.
        threads: ONNX Runtime intra-op threads (1: the maps are small; the tracker runs this next
            to other work on a second core).
        spin: let idle ONNX Runtime workers busy-wait (off: see ``BackboneRunner``).
        cache_dir: folder for cached exports (``"auto"``: :func:`default_cache_dir`; ``None``: none).
        verify: compare every new session with eager torch on a random probe.
        tolerance: largest accepted difference, relative to ``max(1, max |output|)``.
    """

    __test__ = False  # not a pytest test class, despite the name

    def __init__(
        self,
        net: nn.Module,
        backend: Backend = "auto",
        threads: int = 1,
        spin: bool = False,
        cache_dir: Union[str, os.PathLike, None] = "auto",
        verify: bool = True,
        tolerance: float = 1e-5,
    ) -> None:
        if not hasattr(net, "test_features") or not isinstance(net, nn.Module):
            raise ValueError(f"net: expected a CometNet, got {type(net).__name__}")
        if backend not in ("auto", "onnx", "torch"):
            raise ValueError(f"backend: expected 'auto', 'onnx' or 'torch', got {backend!r}")
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"threads: expected a positive integer, got {threads!r}")
        self.net = net
        self.requested_backend = backend
        self.threads = threads
        self.spin = bool(spin)
        self.verify = bool(verify)
        self.tolerance = float(tolerance)
        self.cache_dir: Path | None = default_cache_dir() if cache_dir == "auto" else (Path(cache_dir) if cache_dir else None)
        self._sessions = SessionCache(self._build, backend, self._give_up, "TestFeatureRunner", label="head ")
        self._digest: str | None = None
        self._onnx_ok = backend != "torch"
        if self._onnx_ok:
            reason = self._unusable_reason()
            if reason is not None:
                self._give_up(reason)

    @property
    def backend(self) -> str:
        """``"onnx"`` while ONNX Runtime is in use, else ``"torch"``."""
        return "onnx" if self._onnx_ok else "torch"

    def prepare(self, block3_hw: tuple[int, int], block4_hw: tuple[int, int], batch: int = 1) -> str:
        """Export and verify the session for these map sizes now (so ``"auto"`` settles up front); returns the backend."""
        if self._onnx_ok:
            self._session((int(batch), (int(block3_hw[0]), int(block3_hw[1])), (int(block4_hw[0]), int(block4_hw[1]))))
        return self.backend

    def __call__(self, test_feats: Mapping[str, Tensor]) -> Tensor | tuple[Tensor, ...]:
        """Same contract as ``net.test_features(test_feats)``."""
        if not self._onnx_ok:
            return self.net.test_features(test_feats)
        b3, b4 = self.net._check_feats(test_feats, "test_feats")  # type: ignore[attr-defined]
        shapes: Shapes = (int(b3.shape[0]), (int(b3.shape[2]), int(b3.shape[3])), (int(b4.shape[2]), int(b4.shape[3])))
        session = self._session(shapes)
        if session is None:
            return self.net.test_features(test_feats)
        feed = {
            "block3": b3.detach().to("cpu", torch.float32).contiguous().numpy(),
            "block4": b4.detach().to("cpu", torch.float32).contiguous().numpy(),
        }
        outs = [torch.from_numpy(np.ascontiguousarray(o)).to(b3.device) for o in session.run(None, feed)]
        return tuple(outs) if len(outs) > 1 else outs[0]

    def __repr__(self) -> str:
        return f"TestFeatureRunner({self.net.config.variant}, backend={self.backend!r}, threads={self.threads})"  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ internals
    def _unusable_reason(self) -> str | None:
        if not onnxruntime_available():
            return "onnxruntime is not installed"
        p = next(self.net.parameters())
        if p.device.type != "cpu":
            return f"the head is on {p.device}; the ONNX Runtime path runs on CPU only"
        if p.dtype != torch.float32:
            return f"the head is {p.dtype}; the ONNX export is float32"
        if self.net.training:
            return "the head is in training mode"
        return None

    def _give_up(self, reason: str) -> None:
        if self.requested_backend == "onnx":
            raise RuntimeError(f"head backend='onnx' unavailable: {reason}")
        log.warning("TestFeatureRunner: using eager torch for the head's test stream, because %s", reason)
        self._onnx_ok = False

    def _session(self, shapes: Shapes) -> Any:
        return self._sessions.get(shapes, f"ONNX export/run of the test stream at {shapes}")

    def _build(self, shapes: Shapes) -> Any:
        tag = ""
        if self.cache_dir is not None:
            if self._digest is None:
                self._digest = weights_digest(self.net)
            batch, (h3, w3), (h4, w4) = shapes
            variant = self.net.config.variant  # type: ignore[attr-defined]
            tag = f"head-{variant}-test-b{batch}-{h3}x{w3}-{h4}x{w4}-{self._digest}-t{torch.__version__}-o{_OPSET}-v{_FORMAT_VERSION}"
        model = cached_export(self.cache_dir, tag, lambda: export_test_features_onnx(self.net, shapes))
        session = make_session(model, self.threads, self.spin)
        if self.verify:
            self._check(session, shapes)
        return session

    def _check(self, session: Any, shapes: Shapes) -> None:
        b3, b4 = _probe(self.net, shapes, seed=1)
        with torch.no_grad():
            want = self.net.test_features({"block3": b3, "block4": b4})
        want = tuple(want) if isinstance(want, (tuple, list)) else (want,)
        got = session.run(None, {"block3": b3.numpy(), "block4": b4.numpy()})
        if len(got) != len(want):
            raise RuntimeError(f"ONNX test stream has {len(got)} outputs, torch {len(want)}")
        for i, (w, g) in enumerate(zip(want, got)):
            ref = w.numpy()
            if g.shape != ref.shape:
                raise RuntimeError(f"output {i}: ONNX shape {g.shape} != torch {ref.shape}")
            err = float(np.abs(g - ref).max())
            scale = max(1.0, float(np.abs(ref).max()))
            if not err <= self.tolerance * scale:
                raise RuntimeError(f"output {i}: ONNX differs from torch by {err:.3g} (max |torch| {scale:.3g})")
