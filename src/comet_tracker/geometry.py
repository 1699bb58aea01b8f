"""Box geometry: the project's single box convention, IoU, centre errors, crops, and Algorithm 1.

Convention (docs/design.md §6.1): a box is float ``xywh`` = (top-left x, top-left y, width, height) in
continuous pixel coordinates. It covers ``[x, x+w) x [y, y+h)`` and its centre is ``(x + w/2, y + h/2)``.
Pixel ``i`` of an image covers ``[i, i+1)``, so its centre sits at ``i + 0.5``. There is no ``(w-1)/2``
anywhere; pytracking's mixed conventions (docs/design.md §5.7) are deliberately not reproduced.

Every function here accepts NumPy arrays and (where it makes sense) torch tensors with a trailing
dimension of 4, and broadcasts over leading dimensions. Torch code paths are differentiable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence, Union

import cv2
import numpy as np
import torch

ArrayLike = Union[np.ndarray, torch.Tensor, Sequence[float]]
Array = Union[np.ndarray, torch.Tensor]

__all__ = [
    "as_box",
    "validate_box",
    "xywh_to_xyxy",
    "xyxy_to_xywh",
    "xywh_to_cxcywh",
    "cxcywh_to_xywh",
    "box_center",
    "box_area",
    "box_iou",
    "center_error",
    "normalized_center_error",
    "center_location_error",
    "CropTransform",
    "crop_transform",
    "sample_crop",
    "generate_proposals",
    "DEFAULT_SIGMA_FACTORS",
]

DEFAULT_SIGMA_FACTORS: tuple[float, ...] = (0.01, 0.05, 0.1, 0.2, 0.3)


# --------------------------------------------------------------------------------------------------
# validation and conversions
# --------------------------------------------------------------------------------------------------
def _to_array(x: ArrayLike) -> Array:
    if isinstance(x, (np.ndarray, torch.Tensor)):
        return x
    return np.asarray(x, dtype=np.float64)


def _check_last_dim(x: Array, name: str) -> None:
    if x.ndim == 0 or x.shape[-1] != 4:
        raise ValueError(f"{name}: expected boxes of shape (..., 4) in xywh, got shape {tuple(x.shape)}")


def _boxes(x: ArrayLike, name: str = "box") -> Array:
    """``x`` as an array or tensor of shape (..., 4); a wrong shape raises ``ValueError`` naming ``name``."""
    b = _to_array(x)
    _check_last_dim(b, name)
    return b


def _same_kind(a: ArrayLike, b: ArrayLike) -> tuple[Array, Array]:
    """``a`` and ``b`` as arrays, or, when either is a torch tensor, both as tensors of its dtype and
    device (so mixed NumPy/torch arguments work and gradients flow through the tensor one)."""
    a, b = _to_array(a), _to_array(b)
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        ref = a if isinstance(a, torch.Tensor) else b
        a = torch.as_tensor(a, dtype=ref.dtype, device=ref.device)
        b = torch.as_tensor(b, dtype=ref.dtype, device=ref.device)
    return a, b


def _all_finite(x: Array) -> bool:
    return bool(torch.isfinite(x).all()) if isinstance(x, torch.Tensor) else bool(np.isfinite(x).all())


def _length(d: Array) -> Array:
    """Euclidean length of the vectors along the last axis."""
    if isinstance(d, torch.Tensor):
        return torch.sqrt((d**2).sum(-1))
    return np.sqrt((d**2).sum(-1))


def as_box(box: ArrayLike, name: str = "box") -> np.ndarray:
    """One xywh box as a float64 array of shape (4,), validated (finite, w > 0, h > 0)."""
    try:
        arr = np.asarray(box, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 4 numbers x, y, w, h, got {box!r}") from None
    if arr.shape != (4,):
        raise ValueError(f"{name}: expected 4 numbers x, y, w, h, got {arr.size}")
    validate_box(arr, name)
    return arr


def validate_box(box: ArrayLike, name: str = "box") -> None:
    """Raise ``ValueError`` naming ``name`` unless every box is finite with positive width and height."""
    arr = _boxes(box, name)
    finite = _all_finite(arr)
    positive = bool(((arr[..., 2] > 0) & (arr[..., 3] > 0)).all())
    if not finite:
        raise ValueError(f"{name}: boxes must be finite, got {np.asarray(arr.tolist())!s}")
    if not positive:
        raise ValueError(f"{name}: box width and height must be > 0 (xywh), got {np.asarray(arr.tolist())!s}")


def _stack(parts: list, like: Array) -> Array:
    if isinstance(like, torch.Tensor):
        return torch.stack(parts, dim=-1)
    return np.stack(parts, axis=-1)


def xywh_to_xyxy(box: ArrayLike) -> Array:
    """(x, y, w, h) -> (x1, y1, x2, y2) with x2 = x + w."""
    b = _boxes(box)
    return _stack([b[..., 0], b[..., 1], b[..., 0] + b[..., 2], b[..., 1] + b[..., 3]], b)


def xyxy_to_xywh(box: ArrayLike) -> Array:
    """(x1, y1, x2, y2) -> (x, y, w, h)."""
    b = _boxes(box)
    return _stack([b[..., 0], b[..., 1], b[..., 2] - b[..., 0], b[..., 3] - b[..., 1]], b)


def xywh_to_cxcywh(box: ArrayLike) -> Array:
    """(x, y, w, h) -> (cx, cy, w, h) with cx = x + w/2."""
    b = _boxes(box)
    return _stack([b[..., 0] + 0.5 * b[..., 2], b[..., 1] + 0.5 * b[..., 3], b[..., 2], b[..., 3]], b)


def cxcywh_to_xywh(box: ArrayLike) -> Array:
    """(cx, cy, w, h) -> (x, y, w, h)."""
    b = _boxes(box)
    return _stack([b[..., 0] - 0.5 * b[..., 2], b[..., 1] - 0.5 * b[..., 3], b[..., 2], b[..., 3]], b)


def box_center(box: ArrayLike) -> Array:
    """Centres (..., 2) of xywh boxes."""
    c = xywh_to_cxcywh(box)
    return c[..., :2]


def box_area(box: ArrayLike) -> Array:
    """Areas (...) of xywh boxes (negative sizes count as 0)."""
    b = _boxes(box)
    if isinstance(b, torch.Tensor):
        return b[..., 2].clamp(min=0) * b[..., 3].clamp(min=0)
    return np.clip(b[..., 2], 0, None) * np.clip(b[..., 3], 0, None)


# --------------------------------------------------------------------------------------------------
# IoU and centre errors
# --------------------------------------------------------------------------------------------------
def box_iou(a: ArrayLike, b: ArrayLike) -> Array:
    """Elementwise IoU of broadcastable ``(..., 4)`` xywh boxes.

    Works on NumPy arrays and torch tensors (differentiable w.r.t. both arguments). Boxes with zero
    or negative size have IoU 0 with everything; the result is never NaN for finite input.
    """
    a, b = _same_kind(a, b)
    if isinstance(a, torch.Tensor):
        _check_last_dim(a, "a")
        _check_last_dim(b, "b")
        aw, ah = a[..., 2].clamp(min=0), a[..., 3].clamp(min=0)
        bw, bh = b[..., 2].clamp(min=0), b[..., 3].clamp(min=0)
        iw = (torch.minimum(a[..., 0] + aw, b[..., 0] + bw) - torch.maximum(a[..., 0], b[..., 0])).clamp(min=0)
        ih = (torch.minimum(a[..., 1] + ah, b[..., 1] + bh) - torch.maximum(a[..., 1], b[..., 1])).clamp(min=0)
        inter = iw * ih
        union = aw * ah + bw * bh - inter
        safe = torch.where(union > 0, union, torch.ones_like(union))
        # inter <= union algebraically; clamp the last-ulp excess so identical boxes give exactly 1.
        return torch.where(union > 0, (inter / safe).clamp(max=1.0), torch.zeros_like(union))
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    _check_last_dim(a, "a")
    _check_last_dim(b, "b")
    aw, ah = np.clip(a[..., 2], 0, None), np.clip(a[..., 3], 0, None)
    bw, bh = np.clip(b[..., 2], 0, None), np.clip(b[..., 3], 0, None)
    iw = np.clip(np.minimum(a[..., 0] + aw, b[..., 0] + bw) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 1] + ah, b[..., 1] + bh) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    union = aw * ah + bw * bh - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return np.minimum(iou, 1.0)


def center_error(a: ArrayLike, b: ArrayLike) -> Array:
    """Euclidean distance (pixels) between the centres of broadcastable xywh boxes."""
    return _length(box_center(a) - box_center(b))


def normalized_center_error(pred: ArrayLike, gt: ArrayLike) -> Array:
    """Centre distance after dividing both centres by the GT (w, h) (normalised precision).

    ``gt`` must be finite with positive size (the division would otherwise give inf/NaN silently).
    """
    g = _to_array(gt)
    validate_box(g, "gt")
    cp, cg = box_center(pred), box_center(g)
    return _length((cp - cg) / g[..., 2:4])


def center_location_error(gt: ArrayLike, pred: ArrayLike, clamp: float | None = None) -> Array:
    """The paper's normalised centre location error ``CLE = ((cx_G - cx_P)/w_G, (cy_G - cy_P)/h_G)``.

    Sign is GT minus prediction and normalisation is by the GT size (paper Sec. 3.2; docs/decisions.md D21).
    With ``clamp``, values are clipped to ``[-clamp, clamp]`` (the training target, docs/decisions.md D7).
    Returns ``(..., 2)``. ``gt`` must be finite with positive size and ``pred`` finite: a zero GT size
    would otherwise turn into an inf/NaN training target without a word.
    """
    g, p = _same_kind(gt, pred)
    validate_box(g, "gt")
    _check_last_dim(p, "pred")
    if not _all_finite(p):
        raise ValueError("pred: boxes must be finite (got NaN or inf)")
    cg, cp = box_center(g), box_center(p)
    cle = (cg - cp) / g[..., 2:4]
    if clamp is not None:
        cle = cle.clamp(-clamp, clamp) if isinstance(cle, torch.Tensor) else np.clip(cle, -clamp, clamp)
    return cle


# --------------------------------------------------------------------------------------------------
# crops
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CropTransform:
    """A square image window resized to ``output_size``: the crop of training and tracking.

    The window has side ``side`` (image px) and centre ``center`` (image px, continuous). A point maps
    image -> crop as ``(p - (center - side/2)) * scale`` with ``scale = output_size / side``; the inverse
    is exact, so ``box_to_image(box_to_crop(b)) == b`` up to float rounding.
    """

    center: tuple[float, float]
    side: float
    output_size: int

    @property
    def scale(self) -> float:
        """Crop pixels per image pixel."""
        return self.output_size / self.side

    @property
    def origin(self) -> tuple[float, float]:
        """Image coordinates of the crop's top-left corner."""
        return (self.center[0] - 0.5 * self.side, self.center[1] - 0.5 * self.side)

    def points_to_crop(self, pts: ArrayLike) -> Array:
        p = _to_array(pts)
        ox, oy = self.origin
        s = self.scale
        return _stack([(p[..., 0] - ox) * s, (p[..., 1] - oy) * s], p)

    def points_to_image(self, pts: ArrayLike) -> Array:
        p = _to_array(pts)
        ox, oy = self.origin
        s = self.scale
        return _stack([p[..., 0] / s + ox, p[..., 1] / s + oy], p)

    def box_to_crop(self, box: ArrayLike) -> Array:
        """xywh box(es) from image to crop coordinates."""
        b = _boxes(box)
        ox, oy = self.origin
        s = self.scale
        return _stack([(b[..., 0] - ox) * s, (b[..., 1] - oy) * s, b[..., 2] * s, b[..., 3] * s], b)

    def box_to_image(self, box: ArrayLike) -> Array:
        """xywh box(es) from crop to image coordinates."""
        b = _boxes(box)
        ox, oy = self.origin
        s = self.scale
        return _stack([b[..., 0] / s + ox, b[..., 1] / s + oy, b[..., 2] / s, b[..., 3] / s], b)


def crop_transform(
    center: Sequence[float],
    target_wh: Sequence[float],
    search_area_factor: float = 5.0,
    output_size: int = 288,
) -> CropTransform:
    """Square window of side ``search_area_factor * sqrt(w*h)`` around ``center`` (paper: area 5^2 x target)."""
    w, h = float(target_wh[0]), float(target_wh[1])
    if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
        raise ValueError(f"target_wh: expected positive finite (w, h), got {tuple(target_wh)}")
    cx, cy = float(center[0]), float(center[1])
    if not (math.isfinite(cx) and math.isfinite(cy)):
        raise ValueError(f"center: expected finite (cx, cy), got {tuple(center)}")
    if not (math.isfinite(float(search_area_factor)) and search_area_factor > 0):
        raise ValueError(f"search_area_factor: expected a positive finite number, got {search_area_factor!r}")
    try:
        size_ok = float(output_size).is_integer() and output_size >= 1
    except (TypeError, ValueError):
        size_ok = False
    if not size_ok:
        raise ValueError(f"output_size: expected a positive integer, got {output_size!r}")
    return CropTransform((cx, cy), search_area_factor * math.sqrt(w * h), int(output_size))


def _check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array HxW or HxWxC, got {type(image).__name__}")
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[2] not in (1, 3, 4) or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{name}: expected HxW or HxWx{{1,3,4}} pixels, got shape {image.shape}")
    return image


def sample_crop(
    image: np.ndarray,
    transform: CropTransform,
    interpolation: int = cv2.INTER_LINEAR,
    antialias: bool = True,
) -> np.ndarray:
    """Cut ``transform``'s window out of ``image`` and resize it to ``output_size`` x ``output_size``.

    Pixels outside the image are filled by border replication. The mapping is exactly the continuous
    transform of :class:`CropTransform` (pixel centres at ``i + 0.5``), implemented with one affine warp.
    When the window is shrunk by more than 2x, the relevant image region is first reduced by an integer
    factor with area averaging (``antialias``), as ATOM's strided subsampling does, so tiny crops of
    4K frames do not alias. Returns an array with the image's dtype and channel count (HxW stays HxW).
    """
    img = _check_image(image)
    squeeze = image.ndim == 2
    if not isinstance(transform, CropTransform):
        raise ValueError(f"transform: expected a CropTransform, got {type(transform).__name__}")
    out = transform.output_size
    ox, oy = transform.origin
    s = transform.scale  # crop px per image px
    src = img
    off_x = off_y = 0.0  # image coordinates of src's (0, 0) corner
    fx = fy = 1.0  # src px per image px
    if antialias and s < 0.5:
        df = int(math.floor(1.0 / s))
        H, W = img.shape[:2]
        x0 = int(math.floor(ox)) - df
        y0 = int(math.floor(oy)) - df
        x1 = int(math.ceil(ox + transform.side)) + df
        y1 = int(math.ceil(oy + transform.side)) + df
        x0c, y0c = max(0, x0), max(0, y0)
        x1c, y1c = min(W, x1), min(H, y1)
        if x1c - x0c >= df and y1c - y0c >= df:
            region = img[y0c:y1c, x0c:x1c]
            rw = max(1, int(round((x1c - x0c) / df)))
            rh = max(1, int(round((y1c - y0c) / df)))
            src = cv2.resize(region, (rw, rh), interpolation=cv2.INTER_AREA)
            if src.ndim == 2:
                src = src[:, :, None]
            off_x, off_y = float(x0c), float(y0c)
            fx, fy = rw / (x1c - x0c), rh / (y1c - y0c)
    # Continuous mapping crop -> src:  u_src = ((u_crop / s) + ox - off_x) * fx.  With pixel centres at
    # i + 0.5 on both sides:  i_src = A * i_crop + b,  A = fx / s,  b = (0.5 / s + ox - off_x) * fx - 0.5.
    ax, ay = fx / s, fy / s
    bx = (0.5 / s + ox - off_x) * fx - 0.5
    by = (0.5 / s + oy - off_y) * fy - 0.5
    M = np.array([[ax, 0.0, bx], [0.0, ay, by]], dtype=np.float64)
    warped = cv2.warpAffine(
        src,
        M,
        (out, out),
        flags=interpolation | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    if warped.ndim == 2 and not squeeze:
        warped = warped[:, :, None]
    if squeeze and warped.ndim == 3:
        warped = warped[:, :, 0]
    return warped


# --------------------------------------------------------------------------------------------------
# Algorithm 1: offline proposal generation
# --------------------------------------------------------------------------------------------------
def generate_proposals(
    box: ArrayLike,
    num: int,
    min_iou: float,
    max_iter: int,
    rng: np.random.Generator | int | None = None,
    sigma_factors: Sequence[float] = DEFAULT_SIGMA_FACTORS,
    on_exhaust: Literal["best", "last"] = "best",
    integer_rounding: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's Algorithm 1: ``num`` Gaussian-jittered copies of ``box`` with IoU >= ``min_iou``.

    For each proposal a sigma factor is drawn uniformly from ``sigma_factors`` (the paper's "randomly
    selected variance"); the noise std is ``p = sigma * sqrt(w*h)`` for all four of centre x, centre y,
    w and h (additive). Draws repeat until IoU >= ``min_iou`` or ``max_iter`` draws were made (the
    do-while of Algorithm 1; no sigma decay). As in ATOM's ``perturb_box``, a width or height <= 1 is
    replaced by ``size * U(0.15, 0.5)`` and, with ``integer_rounding``, boxes are rounded to whole pixels.
    When no draw passes, ``on_exhaust="best"`` keeps the highest-IoU draw (docs/decisions.md D4) and ``"last"``
    keeps the last one (ATOM's behaviour).

    Returns ``(proposals (num, 4) xywh float64, ious (num,))``. Seeded by ``rng`` (a Generator or int).
    """
    b = as_box(box, "box")
    if not isinstance(num, (int, np.integer)) or num < 0:
        raise ValueError(f"num: expected a non-negative integer, got {num!r}")
    if not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter: expected an integer >= 1, got {max_iter!r}")
    if not (0.0 <= float(min_iou) <= 1.0):
        raise ValueError(f"min_iou: expected a value in [0, 1], got {min_iou!r}")
    if on_exhaust not in ("best", "last"):
        raise ValueError(f"on_exhaust: expected 'best' or 'last', got {on_exhaust!r}")
    sig = np.asarray(sigma_factors, dtype=np.float64)
    if sig.ndim != 1 or sig.size == 0 or not np.all(np.isfinite(sig)) or np.any(sig < 0):
        raise ValueError(f"sigma_factors: expected non-negative numbers, got {sigma_factors!r}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    if num == 0:
        return np.zeros((0, 4)), np.zeros((0,))

    cx, cy = b[0] + 0.5 * b[2], b[1] + 0.5 * b[3]
    sigma = sig[rng.integers(0, sig.size, size=num)]  # one sigma per proposal
    p = (sigma * math.sqrt(b[2] * b[3]))[:, None]  # (num, 1)
    noise = rng.standard_normal((num, max_iter, 4))
    ncx = cx + p * noise[..., 0]
    ncy = cy + p * noise[..., 1]
    nw = b[2] + p * noise[..., 2]
    nh = b[3] + p * noise[..., 3]
    fallback = rng.uniform(0.15, 0.5, size=(num, max_iter, 4))
    nw = np.where(nw <= 1, b[2] * fallback[..., 0], nw)
    nh = np.where(nh <= 1, b[3] * fallback[..., 1], nh)
    cand = np.stack([ncx - 0.5 * nw, ncy - 0.5 * nh, nw, nh], axis=-1)
    if integer_rounding:
        cand = np.round(cand)
        cand[..., 2] = np.where(cand[..., 2] <= 1, b[2] * fallback[..., 2], cand[..., 2])
        cand[..., 3] = np.where(cand[..., 3] <= 1, b[3] * fallback[..., 3], cand[..., 3])
    ious = box_iou(cand, b[None, None, :])  # (num, max_iter)
    passed = ious >= min_iou
    first = np.argmax(passed, axis=1)
    any_pass = passed.any(axis=1)
    fallback_idx = np.argmax(ious, axis=1) if on_exhaust == "best" else np.full(num, max_iter - 1)
    idx = np.where(any_pass, first, fallback_idx)
    rows = np.arange(num)
    return cand[rows, idx], ious[rows, idx]
