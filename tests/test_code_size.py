"""A ratchet on module and function size in ``src/``: no module over 700 lines and no function over 80,
except the ones listed here, which may not grow past their cap (their size when the list was made,
plus a small margin). Splitting one of them lowers or removes its entry; a new oversized module or
function fails until it is split or, for one documented algorithm, listed with a reason.
"""
from __future__ import annotations

import ast
from pathlib import Path

import comet_tracker

PACKAGE = Path(comet_tracker.__file__).resolve().parent
MODULE_LINES = 700
FUNCTION_LINES = 80

# module (relative to the package) -> cap on its line count; each is a known split still to do (none left)
MODULE_CAPS: dict[str, int] = {}

# "module:function" -> cap on its length in lines
FUNCTION_CAPS = {
    "track/refine.py:refine_boxes": 106,  # Algorithm 2, one documented algorithm
}


def _sizes() -> tuple[dict[str, int], dict[str, int]]:
    modules, functions = {}, {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE).as_posix()
        text = path.read_text(encoding="utf-8")
        modules[rel] = len(text.splitlines())
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                key = f"{rel}:{node.name}"
                functions[key] = max(functions.get(key, 0), node.end_lineno - node.lineno + 1)
    return modules, functions


def test_no_module_or_function_grows_past_its_limit():
    modules, functions = _sizes()
    too_big = [f"{m}: {n} lines (limit {MODULE_CAPS.get(m, MODULE_LINES)})" for m, n in sorted(modules.items())
               if n > MODULE_CAPS.get(m, MODULE_LINES)]
    too_long = [f"{f}: {n} lines (limit {FUNCTION_CAPS.get(f, FUNCTION_LINES)})" for f, n in sorted(functions.items())
                if n > FUNCTION_CAPS.get(f, FUNCTION_LINES)]
    assert not too_big and not too_long, "split these (or, for one documented algorithm, list it):\n" + "\n".join(too_big + too_long)


def test_the_exceptions_list_only_what_still_needs_one():
    """An entry whose module or function shrank under the plain limit (or is gone) is removed, so the list stays true."""
    modules, functions = _sizes()
    stale = [m for m in MODULE_CAPS if modules.get(m, 0) <= MODULE_LINES]
    stale += [f for f in FUNCTION_CAPS if functions.get(f, 0) <= FUNCTION_LINES]
    assert not stale, f"no longer over the limit, drop from the lists: {stale}"
