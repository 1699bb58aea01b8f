"""Reader options: which keyword options each dataset reader takes, with their types, checked in one place.

A reader's ``load(root, split=None, sequences=None, ...)`` takes its options either as keyword
parameters with type hints (``folder``'s ``canvas: bool``, ``nfs``'s ``fps: int``, ``got10k``'s
``split_file``, ``synthetic``'s ``num_sequences``...) or, when it dispatches on them itself, through
``**options`` plus a module-level ``OPTIONS`` table or function of the split (the detection readers,
whose options depend on the format). :func:`reader_options` merges both into one ``{name: type}`` table, and :func:`check_options` validates a mapping against
it: an unknown name is an error that lists the valid ones (with close matches), a wrong type an
error that names the option, and TOML/CLI values are converted where that is lossless (a list to a
tuple, an integer to a float, ``"true"`` to a flag). ``load_dataset`` and the training config both
call it (through ``comet_tracker.data.check_dataset_options``), so
``--dataset-option canvas=ture`` and ``options = { num_sequencs = 3 }`` fail before any data is read.
"""
from __future__ import annotations

import difflib
import inspect
import typing
from types import ModuleType
from typing import Any, Mapping, Optional

import numpy as np

from ..config import ConfigError, _coerce

__all__ = ["reader_options", "check_options", "as_flag"]

# the positional part of every reader's load(); not options
_READER_PARAMETERS = ("root", "split", "sequences")


def reader_options(reader: ModuleType, split: Optional[str] = None) -> dict[str, Any]:
    """``{option: type}`` for a reader module reading ``split`` (see the module docstring); ``{}`` when it
    takes none. A module whose options depend on the split makes ``OPTIONS`` a function of it."""
    load = reader.load
    try:
        hints = typing.get_type_hints(load)
    except NameError:  # a hint that names a type-checking-only import: those options take anything
        hints = {}
    out: dict[str, Any] = {}
    for p in inspect.signature(load).parameters.values():
        if p.name in _READER_PARAMETERS or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        out[p.name] = hints.get(p.name, Any)
    declared = getattr(reader, "OPTIONS", {})
    for key, tp in dict(declared(split) if callable(declared) else declared).items():
        out.setdefault(key, tp)
    return out


_TRUE, _FALSE = ("true", "1", "yes"), ("false", "0", "no")


def as_flag(value: Any, option: str, dataset: str) -> bool:
    """A boolean option given as a bool or in its string form (``true``/``1``/``yes``, ``false``/``0``/``no``)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
        return value.strip().lower() in _TRUE
    raise ConfigError(f"{dataset}: option {option!r} expects true or false, got {value!r}")


def check_options(reader: ModuleType, options: Mapping[str, Any], label: str, split: Optional[str] = None) -> dict[str, Any]:
    """``options`` for a reader module, checked and converted (see the module docstring).

    ``label`` begins every message (the dataset name, or a config path such as
    ``"data.datasets (folder).options"``); raises ``ConfigError`` (a ``ValueError``) naming the option.
    """
    accepted = reader_options(reader, split)
    out: dict[str, Any] = {}
    for key, value in options.items():
        if key not in accepted:
            close = difflib.get_close_matches(key, list(accepted), n=3, cutoff=0.6)
            hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
            valid = ", ".join(sorted(accepted)) if accepted else "none"
            raise ConfigError(f"{label}: unknown option {key!r}{hint}; valid options: {valid}")
        tp = accepted[key]
        out[key] = as_flag(value, key, label) if tp is bool else _coerce(value, tp, f"{label}: option {key!r}")
    return out
