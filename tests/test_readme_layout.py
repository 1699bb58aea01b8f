"""The README's Layout section names every module of the package, so the map a newcomer reads first
matches the tree (a new module without a line there fails here)."""
from __future__ import annotations

import re
from pathlib import Path

import comet_tracker

PACKAGE = Path(comet_tracker.__file__).resolve().parent
README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_layout_section_names_every_module():
    text = README.read_text(encoding="utf-8")
    assert "## Layout" in text
    layout = text[text.index("## Layout"):]
    missing = [
        p.relative_to(PACKAGE).as_posix()
        for p in sorted(PACKAGE.rglob("*.py"))
        if p.name not in ("__init__.py", "__main__.py", "_version.py")
        and not re.search(rf"\b{re.escape(p.stem)}\b", layout)
    ]
    assert not missing, f"README.md ## Layout does not name: {missing}"
