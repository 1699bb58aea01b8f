"""A tracker's scores broken down by sequence attribute and by target size, for the report's tables.

Attribute rows use the sequence-level flags the dataset readers put in ``Sequence.attributes``
(boolean values only); each cell is the OTB mean over the sequences that have the attribute, and the
columns follow the COMET paper's Tables 3 (UAVDT) and 4 (VisDrone-2019) where the dataset has one.
The size slices pool *frames* by the ground truth's ``sqrt(w*h)`` (``metrics.SIZE_BINS``): every frame
in a slice counts once (several runs of a sequence share one vote), because a per-sequence mean would
let a sequence with two frames in a slice weigh as much as one with two hundred.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Iterable, Optional, Sequence as Seq

import numpy as np

from ..data.sequence import Sequence
from .metrics import SIZE_BINS, Curves, FrameErrors, mean_curves, pooled_curves, target_size

if TYPE_CHECKING:  # pragma: no cover
    from .report import TrackerScore

__all__ = ["PAPER_ATTRIBUTES", "attribute_names", "attribute_curves", "size_curves"]

# Column order of the COMET paper's Table 3 (UAVDT, precision) and Table 4 (VisDrone-2019, AUC).
PAPER_ATTRIBUTES: dict[str, tuple[str, ...]] = {
    "uavdt": ("BC", "CM", "OM", "SO", "IV", "OB", "SV", "LO", "LT"),
    "visdrone": ("ARC", "BC", "CM", "FM", "FOC", "IV", "LR", "OV", "POC", "SOB", "SV", "VC"),
}


def _flag(v: Any) -> Optional[bool]:
    """``v`` as an attribute flag: a bool for boolean values, None for anything else (not a flag)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    return None


def attribute_names(sequences: Seq[Sequence], dataset: str = "") -> list[str]:
    """Boolean attribute flags present in ``sequences``, in the paper's column order where it has one."""
    present = {k for s in sequences for k, v in s.attributes.items() if _flag(v) is not None}
    key = dataset.lower().replace("-", "").replace("_", "")
    order = next((cols for name, cols in PAPER_ATTRIBUTES.items() if key.startswith(name)), ())
    first = [a for a in order if a in present]
    return first + sorted(present - set(first))


def attribute_curves(
    score: TrackerScore, sequences: Seq[Sequence], attributes: Iterable[str]
) -> dict[str, tuple[Optional[Curves], int]]:
    """Per attribute: the mean curves over the sequences flagged with it, and how many there are."""
    out: dict[str, tuple[Optional[Curves], int]] = {}
    for a in attributes:
        names = [s.name for s in sequences if _flag(s.attributes.get(a)) and s.name in score.sequences]
        curves = [score.sequences[n].curves for n in names]
        out[a] = (mean_curves(curves) if curves else None, len(names))
    return out


def size_curves(score: TrackerScore) -> dict[str, Optional[Curves]]:
    """Frame-pooled curves per target-size slice (``metrics.SIZE_BINS``); None for an empty slice."""
    out: dict[str, Optional[Curves]] = {}
    errs: list[FrameErrors] = []
    weights: list[float] = []
    for s in score.sequences.values():
        for e in s.errors:
            errs.append(e)
            weights.append(1.0 / s.runs)
    sizes = [target_size(e.gt) for e in errs]
    for label, lo, hi in SIZE_BINS:
        masks = [np.nan_to_num(z, nan=-1.0) >= lo for z in sizes]
        masks = [m & (np.nan_to_num(z, nan=np.inf) < hi) for m, z in zip(masks, sizes)]
        out[label] = pooled_curves(errs, masks, weights)
    return out
