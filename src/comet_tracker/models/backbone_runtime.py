"""Fast inference of a frozen backbone: the same call as the torch module, run by ONNX Runtime.

On a laptop CPU the backbone dominates tracking time, and ONNX Runtime runs EfficientNet-Lite0 to
stride 16 about twice as fast as eager PyTorch (conv+BN fusion, better depthwise kernels). The
backbone is frozen, so nothing is lost by running it outside autograd.

:class:`BackboneRunner` wraps a backbone built by :func:`~comet_tracker.models.build_backbone`:

* ``runner(images)`` takes the same RGB float ``(B, 3, H, W)`` tensor in ``[0, 1]`` and returns the
  same ``{"block3", "block4"}`` dict of tensors (on the input's device) as ``backbone(images)``.
* The torch module is exported to ONNX **in memory** (``BytesIO``), once per input height/width
  (TF "same" padding depends on the input size; the batch dimension stays dynamic). Nothing is
  written into the package. Optionally the exported model is cached on disk under
  ``$COMET_TRACKER_CACHE`` (default ``~/.cache/comet-tracker``) keyed by a hash of the weights, the
  input size and the torch/opset versions, so later start-ups skip the export.
* ``backend="auto"`` uses ONNX Runtime when it imports, the export succeeds and the exported graph
  reproduces the torch outputs on a probe input; otherwise it logs a warning and runs the torch
  module. ``"onnx"`` makes any of those failures an error; ``"torch"`` never exports.
* ``precision="int8"`` quantises the exported graph with the bundled activation ranges
  (:mod:`~comet_tracker.models.backbone_int8`; about 0.8x the float model's CPU time). Its features
  differ from float by design, so its probe check is a cosine bound instead; if int8 cannot be built
  (no ranges for this backbone or these weights, another graph, no quantiser, a failed check) the
  runner logs a warning and keeps the float graph (:attr:`BackboneRunner.precision` says which runs).

The exporter is torch's TorchScript-based one (``dynamo=False``, deprecated since torch 2.9 but
present in 2.13): it needs no extra package and works offline. The ``torch.export``-based default
(``dynamo=True``) needs ``onnxscript``, which this project does not depend on. Should a future torch
drop the legacy exporter, the export fails and ``"auto"`` falls back to eager torch.
"""
from __future__ import annotations

import hashlib
import io
import logging
import os
import threading
import warnings
from pathlib import Path
from typing import Any, Callable, Literal, Union

import numpy as np
import torch
from torch import Tensor, nn

from ..caches import BoundedCache
from ..files import atomic_write_bytes
from .backbones import FrozenBackbone, check_images

__all__ = [
    "BackboneRunner",
    "export_backbone_onnx",
    "onnxruntime_available",
    "default_cache_dir",
    "make_session",
    "cached_export",
    "weights_digest",
    "SessionCache",
]

log = logging.getLogger(__name__)

Backend = Literal["auto", "onnx", "torch"]
Precision = Literal["float32", "int8"]
_OPSET = 17
_FORMAT_VERSION = "1"  # bump when the exported graph's layout changes, to invalidate disk caches
_VERIFY_TOL = 1e-3  # probe tolerance relative to max(1, |output|): real differences are ~1e-5
_MAX_SESSIONS = 4  # distinct input sizes kept alive
_UNBOUNDED = 1 << 30  # SessionCache without max_sessions


def onnxruntime_available() -> bool:
    """Whether ``onnxruntime`` can be imported."""
    try:
        import onnxruntime  # noqa: F401
    except Exception:  # ImportError, or a broken native library
        return False
    return True


def default_cache_dir() -> Path:
    """``$COMET_TRACKER_CACHE`` or ``~/.cache/comet-tracker``, plus ``/onnx``."""
    root = os.environ.get("COMET_TRACKER_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "comet-tracker"
    return base / "onnx"


class _FeatureGraph(nn.Module):
    """The backbone's unchecked feature path with a tuple output, which is what gets exported."""

    def __init__(self, backbone: FrozenBackbone) -> None:
        super().__init__()
        self.backbone = backbone
        self.keys = tuple(backbone.spec.channels)

    def forward(self, images: Tensor) -> tuple[Tensor, ...]:
        feats = self.backbone.features(images)
        return tuple(feats[k] for k in self.keys)


def export_backbone_onnx(backbone: FrozenBackbone, height: int, width: int) -> bytes:
    """Serialised ONNX model of ``backbone``'s feature path for ``(B, 3, height, width)`` inputs.

    The batch dimension is dynamic; outputs are named after the feature maps (``block3``, ``block4``).
    Runs entirely in memory.
    """
    graph = _FeatureGraph(backbone).eval()
    ref = next(backbone.parameters())
    if ref.dtype != torch.float32:
        raise ValueError(f"backbone: ONNX export expects float32 parameters, got {ref.dtype}")
    dummy = torch.rand(1, 3, int(height), int(width), device=ref.device)
    names = list(graph.keys)
    buf = io.BytesIO()
    dynamic = {"images": {0: "batch"}, **{k: {0: "batch"} for k in names}}
    with warnings.catch_warnings():
        # The legacy exporter announces its deprecation, and the input-size-dependent "same" padding
        # is recorded as constants (a TracerWarning): both are expected, the size is fixed per export.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            graph,
            (dummy,),
            buf,
            dynamo=False,
            input_names=["images"],
            output_names=names,
            dynamic_axes=dynamic,
            opset_version=_OPSET,
            do_constant_folding=True,
        )
    return buf.getvalue()


def weights_digest(module: nn.Module) -> str:
    """Hash of every parameter and buffer (names, shapes, values): the disk-cache key of an export."""
    h = hashlib.sha256()
    h.update(type(module).__name__.encode())
    h.update(getattr(getattr(module, "spec", None), "name", "").encode())
    for name, t in module.state_dict().items():
        t = t.detach().to("cpu").contiguous()
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(str(t.dtype).encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:32]


_weights_digest = weights_digest  # old private name


def cached_export(cache_dir: Path | None, tag: str, export) -> bytes:
    """``export()``'s ONNX bytes, read from / written to ``cache_dir/<tag>.onnx`` when a cache is set.

    The write is atomic (a temporary file renamed into place), so concurrent workers never read half
    a file; an unreadable or read-only cache only costs the export.
    """
    path = cache_dir / f"{tag}.onnx" if cache_dir is not None else None
    if path is not None and path.is_file():
        try:
            return path.read_bytes()
        except OSError as e:
            log.debug("cannot read cached %s: %s", path, e)
    data = export()
    if path is not None:
        try:
            atomic_write_bytes(path, data, fsync=False)
        except OSError as e:  # a read-only home is no reason to fail
            log.debug("cannot cache ONNX export at %s: %s", path, e)
    return data


def make_session(model: bytes, threads: int, spin: bool = False):
    """A CPU ONNX Runtime session with ``threads`` intra-op threads, sequential execution, all graph
    optimisations (conv + BatchNorm + activation fusion) and, unless ``spin``, no busy-waiting workers."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
    return ort.InferenceSession(model, sess_options=opts, providers=["CPUExecutionProvider"])


class SessionCache:
    """ONNX Runtime sessions by input shape, with the fall-back policy both runners share.

    ``get(key)`` returns the session for ``key``, building it with ``build(key)`` the first time, or
    ``None`` when ``key`` runs in eager torch. A build failure (export, ONNX Runtime or verification)
    raises when the caller asked for ``backend="onnx"``; the first failure of all calls ``give_up``
    (the whole runner falls back to torch), a later one only sends that shape to torch. Thread-safe.
    ``max_sessions`` keeps the most recently used ones (``None``: all).
    """

    def __init__(
        self,
        build: Callable[[Any], Any],
        requested_backend: str,
        give_up: Callable[[str], None],
        owner: str,
        label: str = "",
        max_sessions: int | None = None,
    ) -> None:
        self._build = build
        self._requested = requested_backend
        self._give_up = give_up
        self._owner = owner  # names the runner in warnings
        self._label = label  # prefixes "backend='onnx'" in errors
        # sessions live in the package's one bounded cache; builds (torch.onnx.export, session
        # creation) are serialised by a lock of their own, since export is not safe to run concurrently
        self._sessions: BoundedCache[Any, Any] = BoundedCache(max_sessions or _UNBOUNDED, name=f"{owner} sessions")
        self._failed: set = set()
        self._lock = threading.Lock()  # guards _failed and serialises builds

    def _build_locked(self, key: Any) -> Any:
        with self._lock:
            return self._build(key)

    def get(self, key: Any, describe: str) -> Any:
        """``describe``: what failed, for the messages (e.g. ``"ONNX export/run at 288x288"``)."""
        session = self._sessions.get(key)
        if session is not None:
            return session
        with self._lock:
            if key in self._failed:
                return None
        try:
            return self._sessions.get_or_create(key, lambda: self._build_locked(key))
        except Exception as e:  # export, ONNX Runtime or verification failure
            reason = f"{describe} failed ({type(e).__name__}: {e})"
            if self._requested == "onnx":
                raise RuntimeError(f"{self._label}backend='onnx': {reason}") from e
            with self._lock:
                first = not len(self._sessions) and not self._failed
                self._failed.add(key)
            if first:
                self._give_up(reason)
            else:
                log.warning("%s: %s; this shape runs in eager torch", self._owner, reason)
            return None


class BackboneRunner:
    """Run a frozen backbone with ONNX Runtime (or torch), with the backbone's own call signature.

    Args:
        backbone: a module from :func:`~comet_tracker.models.build_backbone`.
        backend: ``"auto"`` (ONNX Runtime if it works, else torch with a warning), ``"onnx"`` (ONNX
            Runtime or an error) or ``"torch"``.
        threads: ONNX Runtime intra-op threads; default ``torch.get_num_threads()``.
        input_size: an input ``size`` or ``(height, width)`` exported (and verified) at construction,
            so ``"auto"`` settles its backend up front; other sizes are exported on first use.
            ``None`` exports lazily only.
        cache_dir: folder for cached exports; ``"auto"`` = :func:`default_cache_dir`, ``None`` = no
            disk cache (the export then happens once per process and size).
        verify: compare each new ONNX session with the torch module on a random probe and reject it
            (fallback in ``"auto"``, error in ``"onnx"``) if outputs differ by more than 1e-3 of
            their magnitude.
        spin: let ONNX Runtime's idle worker threads busy-wait for the next call. Off by default:
            between backbone calls the tracker runs torch code on the same few cores, and spinning
            threads slowed both down about 2x on a loaded 2-core machine.
        max_batch: run a larger batch in chunks of this many images (``None``: in one call). ONNX
            Runtime's memory arena keeps the activations of the largest batch it ever ran for the
            life of the session, so one call on the tracker's ~30 augmented first-frame crops would
            pin ~600 MB for good; chunks of 2 pin ~25 MB for a few percent more initialisation time.
            Outputs are identical (every image is computed independently).
        precision: ``"float32"`` or ``"int8"`` (module docstring); int8 needs the ONNX Runtime path.

    ONNX Runtime here is its CPU build, so a backbone on another device always runs in torch
    (``"auto"``) or is an error (``"onnx"``).
    """

    def __init__(
        self,
        backbone: FrozenBackbone,
        backend: Backend = "auto",
        threads: int | None = None,
        input_size: int | tuple[int, int] | None = 288,
        cache_dir: Union[str, os.PathLike, None] = "auto",
        verify: bool = True,
        spin: bool = False,
        max_batch: int | None = 2,
        precision: Precision = "float32",
    ) -> None:
        if not isinstance(backbone, FrozenBackbone):
            raise ValueError(f"backbone: expected a module from build_backbone, got {type(backbone).__name__}")
        if backend not in ("auto", "onnx", "torch"):
            raise ValueError(f"backend: expected 'auto', 'onnx' or 'torch', got {backend!r}")
        if threads is not None and (not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads: expected a positive integer or None, got {threads!r}")
        if max_batch is not None and (isinstance(max_batch, bool) or not isinstance(max_batch, int) or max_batch < 1):
            raise ValueError(f"max_batch: expected a positive integer or None, got {max_batch!r}")
        if precision not in ("float32", "int8"):
            raise ValueError(f"precision: expected 'float32' or 'int8', got {precision!r}")
        self.max_batch = max_batch
        size: tuple[int, int] | None = None
        if input_size is not None:
            pair = (input_size, input_size) if isinstance(input_size, int) else tuple(input_size)
            if len(pair) != 2 or not all(isinstance(v, int) and v >= 16 for v in pair):
                raise ValueError(f"input_size: expected None, an int or (height, width) of ints >= 16, got {input_size!r}")
            size = (int(pair[0]), int(pair[1]))
        self.backbone = backbone
        self.requested_backend = backend
        self.threads = threads if threads is not None else max(1, torch.get_num_threads())
        self.verify = bool(verify)
        self.spin = bool(spin)
        if cache_dir == "auto":
            self.cache_dir: Path | None = default_cache_dir()
        elif cache_dir is None:
            self.cache_dir = None
        else:
            self.cache_dir = Path(cache_dir)
        self._sessions = SessionCache(self._build_session, backend, self._give_up_onnx,
                                      f"BackboneRunner({backbone.spec.name})", max_sessions=_MAX_SESSIONS)
        self._digest: str | None = None
        self._onnx_ok = backend != "torch"
        if self._onnx_ok:
            reason = self._onnx_unusable_reason()
            if reason is not None:
                self._give_up_onnx(reason)
        self.requested_precision = precision
        self._int8_ranges = self._load_int8_ranges() if precision == "int8" else None
        if self._onnx_ok and size is not None:
            self._session(size)

    # ------------------------------------------------------------------ public
    @property
    def backend(self) -> str:
        """``"onnx"`` while ONNX Runtime is in use, else ``"torch"``."""
        return "onnx" if self._onnx_ok else "torch"

    @property
    def precision(self) -> str:
        """``"int8"`` while the quantised graph is in use, else ``"float32"``."""
        return "int8" if self._onnx_ok and self._int8_ranges is not None else "float32"

    @property
    def spec(self):
        return self.backbone.spec

    @property
    def channels(self) -> dict[str, int]:
        return self.backbone.channels

    @property
    def strides(self) -> dict[str, int]:
        return self.backbone.strides

    def __call__(self, images: Tensor) -> dict[str, Tensor]:
        """Same contract as ``backbone(images)``: RGB float ``(B, 3, H, W)`` in ``[0, 1]`` -> feature dict."""
        check_images(images, "images")
        return self.features(images)

    def features(self, images: Tensor) -> dict[str, Tensor]:
        """:meth:`__call__` without the input checks (a full pass over the pixels), for callers that
        build the input themselves -- the tracker's own crops are ``(1, 3, S, S)`` in ``[0, 1]``."""
        if not self._onnx_ok:
            return self._torch_features(images)
        hw = (int(images.shape[2]), int(images.shape[3]))
        session = self._session(hw)
        if session is None:  # this size failed to export in "auto" mode
            return self._torch_features(images)
        x = images.detach().to("cpu", torch.float32).contiguous().numpy()
        step = self.max_batch or x.shape[0]
        if x.shape[0] <= step:
            outs = session.run(None, {"images": x})  # type: ignore[attr-defined]
        else:
            parts = [session.run(None, {"images": x[i:i + step]}) for i in range(0, x.shape[0], step)]
            outs = [np.concatenate([p[k] for p in parts], axis=0) for k in range(len(parts[0]))]
        keys = tuple(self.backbone.spec.channels)
        return {k: torch.from_numpy(np.ascontiguousarray(o)).to(images.device) for k, o in zip(keys, outs)}

    def _torch_features(self, images: Tensor) -> dict[str, Tensor]:
        with torch.inference_mode():
            return dict(self.backbone.features(images.to(next(self.backbone.parameters()).dtype)))

    def __repr__(self) -> str:
        return (f"BackboneRunner({self.backbone.spec.name}, backend={self.backend!r}, precision={self.precision!r}, "
                f"threads={self.threads})")

    # ------------------------------------------------------------------ internals
    def _onnx_unusable_reason(self) -> str | None:
        if not onnxruntime_available():
            return "onnxruntime is not installed (pip install onnxruntime)"
        device = next(self.backbone.parameters()).device
        if device.type != "cpu":
            return f"the backbone is on {device}; the ONNX Runtime path runs on CPU only"
        return None

    def _give_up_onnx(self, reason: str) -> None:
        if self.requested_backend == "onnx":
            raise RuntimeError(f"backend='onnx' unavailable: {reason}")
        if self.requested_backend == "auto":
            log.warning("BackboneRunner(%s): using eager torch, because %s", self.backbone.spec.name, reason)
        self._onnx_ok = False

    def _session(self, hw: tuple[int, int]):
        return self._sessions.get(hw, f"ONNX export/run at {hw[0]}x{hw[1]}")

    def _weights_digest(self) -> str:
        if self._digest is None:
            self._digest = weights_digest(self.backbone)
        return self._digest

    def _cache_tag(self, hw: tuple[int, int]) -> str:
        """Disk-cache name of the float export at ``hw`` ("" without a cache): backbone, size, weights,
        torch and opset versions, and the export layout."""
        if self.cache_dir is None:
            return ""
        return (f"{self.backbone.spec.name}-{hw[0]}x{hw[1]}-{self._weights_digest()}-t{torch.__version__}"
                f"-o{_OPSET}-v{_FORMAT_VERSION}")

    def _model_bytes(self, hw: tuple[int, int]) -> bytes:
        return cached_export(self.cache_dir, self._cache_tag(hw), lambda: export_backbone_onnx(self.backbone, *hw))

    def _load_int8_ranges(self):
        from .backbone_int8 import Int8Unavailable, load_int8_ranges

        try:
            if not self._onnx_ok:
                raise Int8Unavailable("the int8 backbone runs in ONNX Runtime, and this runner uses torch")
            ranges = load_int8_ranges(self.backbone.spec.name)
            if ranges.weights_digest != self._weights_digest():
                raise Int8Unavailable("the bundled int8 ranges were measured with other backbone weights")
            return ranges
        except Int8Unavailable as e:
            log.warning("BackboneRunner(%s): int8 unavailable (%s); running float32", self.backbone.spec.name, e)
            return None

    def _int8_bytes(self, hw: tuple[int, int]) -> bytes:
        import onnxruntime

        from .backbone_int8 import quantize_backbone_onnx

        ranges = self._int8_ranges
        tag = self._cache_tag(hw)
        if tag:  # the float export's name, plus the ranges and the quantiser's version
            tag += f"-int8-{ranges.sha256[:16]}-ort{onnxruntime.__version__}"
        return cached_export(self.cache_dir, tag,
                             lambda: quantize_backbone_onnx(self._model_bytes(hw), ranges, self._weights_digest()))

    def _build_session(self, hw: tuple[int, int]):
        if self._int8_ranges is not None:
            try:
                session = make_session(self._int8_bytes(hw), self.threads, self.spin)
                if self.verify:
                    self._check_session(session, hw, int8=True)
                return session
            except Exception as e:  # quantiser, ONNX Runtime or the cosine check
                log.warning("BackboneRunner(%s): int8 at %dx%d failed (%s: %s); running float32",
                            self.backbone.spec.name, hw[0], hw[1], type(e).__name__, e)
                self._int8_ranges = None
        session = make_session(self._model_bytes(hw), self.threads, self.spin)
        if self.verify:
            self._check_session(session, hw)
        return session

    def _check_session(self, session, hw: tuple[int, int], int8: bool = False) -> None:
        from .backbone_int8 import MIN_FEATURE_COSINE, feature_cosine

        gen = torch.Generator().manual_seed(0)
        probe = torch.rand(1, 3, *hw, generator=gen)
        with torch.inference_mode():
            want = self.backbone(probe)
        got = session.run(None, {"images": probe.numpy()})
        for (k, w), g in zip(want.items(), got):
            if tuple(g.shape) != tuple(w.shape):
                raise RuntimeError(f"{k}: ONNX output shape {tuple(g.shape)} != torch {tuple(w.shape)}")
            ref = w.numpy()
            if int8:
                cos = feature_cosine([g], [ref])[0]
                if not cos >= MIN_FEATURE_COSINE:
                    raise RuntimeError(f"{k}: int8 features have cosine {cos:.3f} < {MIN_FEATURE_COSINE} against float")
                continue
            err = float(np.abs(g - ref).max())
            if not err <= _VERIFY_TOL * max(1.0, float(np.abs(ref).max())):
                raise RuntimeError(f"{k}: ONNX output differs from torch by {err:.3g} (max |torch| {np.abs(ref).max():.3g})")
