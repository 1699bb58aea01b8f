"""Flag types, help texts and flag-syntax parsers shared by the subcommand modules."""
from __future__ import annotations

from typing import Any, Optional, Sequence

HEAD_HELP = ("a head checkpoint (.safetensors, checkpoint folder or training run folder) to run under the zoo model's "
             "preset: its tracker settings and size bounds; the bundled lost-state fit is for the bundled head, so the "
             "state is the classifier's flag")

TRACKER_SET_HELP = ("override a TrackerConfig setting for this run, repeatable (TOML value syntax; grouped path or flat name, "
                    "e.g. algorithm.box_refinement_iter=3 or lost_motion_model=none)")


def csv_list(text: str) -> list[str]:
    """``"a, b,,c"`` -> ``["a", "b", "c"]`` (the ``A,B`` flags)."""
    return [t.strip() for t in text.split(",") if t.strip()]


def set_overrides(items: Optional[Sequence[str]]) -> dict[str, Any]:
    """``--set KEY=VALUE`` items (TOML values) as ``{key: value}``, the last of a repeated key winning."""
    from ..config import parse_overrides

    return dict(parse_overrides(list(items or [])))


def dataset_options(items: Optional[Sequence[str]]) -> dict[str, Any]:
    """``--dataset-option KEY=VALUE`` items (TOML values) as reader keyword options."""
    from ..config import parse_overrides

    out: dict[str, Any] = {}
    for key, value in parse_overrides(list(items or [])):
        if "." in key:
            raise ValueError(f"--dataset-option {key}: expected a plain option name")
        out[key] = value
    return out
