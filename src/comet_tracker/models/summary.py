"""``comet-tracker models``: every network variant on every backbone, with parameter counts and shapes.

For each backbone the frozen feature extractor is built once (with its bundled ImageNet weights, or
structure only with ``--no-weights``) to count its frozen parameters; the ``block3``/``block4``
shapes at a 288x288 crop follow from the channels and strides the backbone declares (TF "same"
padding and ResNet padding both give ``ceil(288 / stride)``). Each variant's head is built for that backbone's
channels; its trainable parameters are the ones training updates (the backbone's are all frozen).
A backbone whose weight package is not installed is skipped with a note saying how to get it.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import Sequence, TextIO

import torch

from .backbones import BACKBONE_SPECS, build_backbone, list_backbones
from .comet_net import VARIANTS, build_network, count_parameters

__all__ = ["ModelRow", "collect_rows", "format_table", "print_summary", "CROP_SIZE"]

CROP_SIZE = 288


@dataclass(frozen=True)
class ModelRow:
    backbone: str
    variant: str
    trainable: int
    frozen: int
    block3: tuple[int, ...]
    block4: tuple[int, ...]
    head_features: str
    weights: str


def _fmt_shape(s: Sequence[int]) -> str:
    return "x".join(str(v) for v in s)


def _build(name: str, load_weights: bool) -> tuple[torch.nn.Module | None, str]:
    """The backbone and a note on its weights; ``(None, reason)`` when it cannot be built here."""
    if not load_weights:
        with torch.device("meta"):  # structure only: no allocation, no random init
            return build_backbone(name, weights=None), "not loaded (--no-weights)"
    try:
        return build_backbone(name, weights="bundled"), "ImageNet (bundled package)"
    except FileNotFoundError as exc:
        if name in list_backbones():
            # Buildable, but its weights are a user-supplied file (ResNet-50): count the structure.
            return build_backbone(name, weights=None), "user-supplied file (none bundled)"
        return None, str(exc)


def collect_rows(load_weights: bool = True, backbones: Sequence[str] | None = None) -> tuple[list[ModelRow], list[str]]:
    """Rows of the table and notes about skipped backbones."""
    rows: list[ModelRow] = []
    notes: list[str] = []
    for name in backbones or list(BACKBONE_SPECS):
        backbone, weights = _build(name, load_weights)
        if backbone is None:
            notes.append(f"skipped {name}: {weights}")
            continue
        frozen = count_parameters(backbone, trainable=False)
        if count_parameters(backbone, trainable=True):
            notes.append(f"warning: backbone {name} has trainable parameters")
        spec = BACKBONE_SPECS[name]
        b3, b4 = (
            (spec.channels[k], math.ceil(CROP_SIZE / spec.strides[k]), math.ceil(CROP_SIZE / spec.strides[k]))
            for k in ("block3", "block4")
        )
        for variant in VARIANTS:
            with torch.device("meta"):  # counting needs no allocation or initialisation
                net = build_network(variant, name)
            c = net.config
            if net.is_atom:
                head = f"{c.fused_channels}x{_fmt_shape(b3[1:])} + {c.fused_channels}x{_fmt_shape(b4[1:])}"
            else:
                head = f"{c.fused_channels}x{_fmt_shape(b3[1:])}"
            rows.append(
                ModelRow(name, variant, count_parameters(net, trainable=True), frozen, b3, b4, head, weights)
            )
    return rows, notes


def format_table(rows: Sequence[ModelRow]) -> str:
    """Fixed-width text table."""
    header = ("backbone", "variant", "trainable", "frozen", "block3", "block4", "head features", "backbone weights")
    body = [
        (
            r.backbone,
            r.variant,
            f"{r.trainable:,}",
            f"{r.frozen:,}",
            _fmt_shape(r.block3),
            _fmt_shape(r.block4),
            r.head_features,
            r.weights,
        )
        for r in rows
    ]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(header)]
    right = {2, 3}

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    out = [line(header), line(["-" * w for w in widths])]
    prev = None
    for b in body:
        if prev is not None and b[0] != prev:
            out.append("")
        out.append(line(b))
        prev = b[0]
    return "\n".join(out)


def print_summary(load_weights: bool = True, stream: TextIO | None = None) -> None:
    """``comet-tracker models``: print the variant x backbone table (feature shapes at a 288x288 crop) to
    ``stream`` (default stdout); ``load_weights=False`` builds the backbones without their weights."""
    stream = stream or sys.stdout
    rows, notes = collect_rows(load_weights=load_weights)
    print(f"COMET network variants at a {CROP_SIZE}x{CROP_SIZE} crop (shapes are C x H x W per image)", file=stream)
    for v in VARIANTS.values():
        print(f"  {v.name:6s} {v.description}", file=stream)
    print("", file=stream)
    print(format_table(rows), file=stream)
    for note in notes:
        print(note, file=stream)
