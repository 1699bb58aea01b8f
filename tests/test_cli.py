"""The ``comet-tracker`` command's shape: every subcommand's flags and defaults (a public contract,
docs/design.md §6.3), a fast ``--help``, the entry points, and the library kept free of argparse."""
from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from pathlib import Path

import pytest

import comet_tracker
from comet_tracker.cli import build_parser, main

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - 3.10, as comet_tracker.config does
    import tomli as tomllib

PACKAGE = Path(comet_tracker.__file__).resolve().parent
ROOT = PACKAGE.parents[1]

# subcommand -> {flag (or positional dest): default}, as the CLI declared them before it moved into cli/
# (plus --head on track and eval, added since: a trained head under a zoo model's preset)
FLAGS = {
    "demo": {"--output": Path("demo"), "--frames": None, "--seed": None, "--model": "comet-lite0", "--device": "cpu"},
    "track": {"source": None, "--init": None, "--model": "comet-lite0", "--head": None, "--output": Path("track_out"), "--video": False,
              "--device": "cpu", "--max-frames": None, "--no-progress": False, "--force": False, "--set": []},
    "eval": {"--dataset": None, "--root": None, "--tracker": None, "--model": None, "--head": None, "--output": None, "--sequences": None,
             "--dataset-option": [], "--workers": 1, "--runs": 1, "--peer-models": None, "--device": "cpu",
             "--threads": None, "--absent": "exclude", "--set": [], "--perturb": []},
    "report": {"--results": None, "--dataset": None, "--root": None, "--trackers": None, "--output": None,
               "--sequences": None, "--dataset-option": [], "--absent": "exclude"},
    "train": {"--config": None, "--data": [], "--output": None, "--resume": False, "--device": None, "--set": []},
    "bench": {"--model": "comet-lite0", "--frames": 100, "--threads": None, "--device": "cpu", "--real": None, "--set": []},
    "models": {"--no-weights": False},
    "synth": {"--output": None, "--sequences": 10, "--frames": None, "--seed": 0, "--config": None},
}
REQUIRED = {
    "eval": {"--dataset", "--root", "--tracker", "--output"},
    "report": {"--results", "--dataset", "--root"},
    "train": {"--config", "--output"},
    "synth": {"--output"},
}

# modules outside cli/ that may still import argparse, each with the reason; the test below fails once
# one no longer needs its entry
ARGPARSE_ALLOWED: dict[str, str] = {}


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _declared(p: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {(a.option_strings[0] if a.option_strings else a.dest): a for a in p._actions
            if not isinstance(a, argparse._HelpAction)}


def test_the_subcommands_and_their_order_are_unchanged():
    assert list(_subparsers()) == list(FLAGS)


@pytest.mark.parametrize("command", list(FLAGS))
def test_every_subcommand_declares_the_same_flags_and_defaults(command):
    declared = _declared(_subparsers()[command])
    assert list(declared) == list(FLAGS[command])
    assert {k: a.default for k, a in declared.items()} == FLAGS[command]
    assert {k for k, a in declared.items() if a.required and a.option_strings} == REQUIRED.get(command, set())


@pytest.mark.parametrize("command", list(FLAGS))
def test_every_subcommand_help_works_and_lists_its_flags(command, capsys):
    with pytest.raises(SystemExit) as stop:
        main([command, "--help"])
    assert stop.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: comet-tracker {command}")
    for flag in FLAGS[command]:
        assert flag in text


def test_help_imports_no_library_module():
    """``--help`` stays instant: building and using the parser imports neither torch, OpenCV nor the library."""
    code = ("import sys\nfrom comet_tracker.cli import main\n"
            "for c in ['eval', 'track', 'train', 'bench', 'synth', 'report', 'demo', 'models']:\n"
            "    try:\n        main([c, '--help'])\n    except SystemExit:\n        pass\n"
            "heavy = [m for m in sys.modules if m in ('torch', 'cv2', 'numpy') or m.startswith(('comet_tracker.eval', "
            "'comet_tracker.track', 'comet_tracker.train', 'comet_tracker.data', 'comet_tracker.models'))]\n"
            "print('HEAVY', heavy, file=sys.stderr)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "HEAVY []" in proc.stderr


def test_entry_points_all_reach_the_same_parser():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["comet-tracker"] == "comet_tracker.cli:main"
    for module in ("comet_tracker", "comet_tracker.cli"):
        proc = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0 and proc.stdout.strip() == f"comet-tracker {comet_tracker.__version__}", proc.stderr


def _imports_argparse(path: Path) -> bool:
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "argparse" for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "argparse":
            return True
    return False


def test_no_library_module_imports_argparse():
    """Flags live in ``cli/``; the library takes plain arguments, never an ``argparse.Namespace``."""
    users = {p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
             if p.relative_to(PACKAGE).parts[0] != "cli" and _imports_argparse(p)}
    assert users <= set(ARGPARSE_ALLOWED), f"argparse outside comet_tracker/cli/: {sorted(users - set(ARGPARSE_ALLOWED))}"
    stale = set(ARGPARSE_ALLOWED) - users
    assert not stale, f"no longer import argparse, drop from ARGPARSE_ALLOWED: {sorted(stale)}"


def test_only_main_imports_the_cli():
    """The command sits on top of the library: no library module reaches ``comet_tracker.cli``."""
    from test_import_layers import import_graph

    bad = [f"{m} -> {d}" for m, deps in import_graph().items() for d in deps
           if d.startswith("comet_tracker.cli") and not m.startswith("comet_tracker.cli") and m != "comet_tracker.__main__"]
    assert not bad, "library modules importing the CLI:\n" + "\n".join(sorted(bad))


def test_an_init_box_left_of_the_frame_is_taken_as_a_value_not_a_flag(capsys):
    # argparse takes "-5,-3,20,20" for an unknown flag; the CLI joins it to its flag first
    from comet_tracker.cli import build_parser, join_signed_values, main

    args = build_parser().parse_args(join_signed_values(["track", "v.mp4", "--init", "-5,-3.5,20,20"]))
    assert args.init == "-5,-3.5,20,20"
    assert join_signed_values(["track", "v.mp4", "--init", "--model", "m"]) == ["track", "v.mp4", "--init", "--model", "m"]
    from comet_tracker.track.app import parse_box

    assert parse_box(args.init).tolist() == [-5.0, -3.5, 20.0, 20.0]
    assert main(["track", "no-such-video.mp4", "--init", "-5,-3,20,20"]) == 1  # past argparse: the source is what fails
    err = capsys.readouterr().err
    assert "no such video file" in err and "expected one argument" not in err
