"""The trainer end to end on generated data: resume after a real kill, DDP, loss, bad input.

The long runs go through the real command line in subprocesses (``python -m comet_tracker train``
and ``torchrun``), with the bundled EfficientNet-Lite0 backbone and ``configs/smoke.toml``.
"""
from __future__ import annotations

import csv
import json
import logging
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from comet_tracker.cli import main as cli
from comet_tracker.models.checkpoint import load_head
from comet_tracker.train.checkpointing import latest_checkpoint, list_checkpoints, load_training_state
from comet_tracker.train.config import load_train_config
from comet_tracker.train.trainer import KILL_ENV, train

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "smoke.toml"

# 4 epochs x 6 iterations, checkpoints every 4 iterations and at epoch ends (6, 12, 18, 24).
LONG = [
    "--set", "schedule.epochs=4",
    "--set", "schedule.samples_per_epoch=24",
    "--set", "optimizer.lr=1e-3",
    "--set", "checkpoint.every_iterations=4",
    "--set", "validation.samples=16",
]  # fmt: skip


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict[str, str]:
    e = dict(os.environ)
    e.pop(KILL_ENV, None)
    e["COMET_TRACKER_CACHE"] = str(tmp_path_factory.mktemp("onnx-cache"))  # never the user's cache
    e["OMP_NUM_THREADS"] = "1"
    e["PYTHONUNBUFFERED"] = "1"
    return e


def _train(out: Path, env: dict[str, str], *extra: str, kill: str | None = None, launcher: list[str] | None = None):
    e = dict(env)
    if kill is not None:
        e[KILL_ENV] = kill
    cmd = (launcher or [sys.executable, "-m"]) + ["comet_tracker", "train", "--config", str(SMOKE), "--output", str(out), *extra]
    return subprocess.run(cmd, env=e, capture_output=True, text=True, timeout=600)


def _ok(proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stderr[-4000:]}"


def _weights(path: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(str(path))


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "train_log.csv").open() as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory, env) -> Path:
    out = tmp_path_factory.mktemp("reference") / "run"
    _ok(_train(out, env, *LONG))
    return out


@pytest.mark.slow
def test_killed_and_resumed_run_equals_uninterrupted_run(reference_run, env, tmp_path):
    out = tmp_path / "run"
    # 1. Killed (SIGKILL, no clean-up) at step 10: steps 9-10 after the step-8 checkpoint are lost.
    p = _train(out, env, *LONG, kill="10")
    assert p.returncode == -signal.SIGKILL
    assert latest_checkpoint(out).name == "step_00000008"
    # 2. Resumed, then SIGTERM after step 14: it checkpoints that step and exits with 128 + 15.
    p = _train(out, env, *LONG, "--resume", kill="14:term")
    assert p.returncode == 128 + signal.SIGTERM, p.stderr[-3000:]
    assert "SIGTERM" in p.stderr and latest_checkpoint(out).name == "step_00000014"
    # 3. Resumed, then killed inside the step-20 checkpoint write (files written, not renamed).
    p = _train(out, env, *LONG, "--resume", kill="20:checkpoint")
    assert p.returncode == -signal.SIGKILL
    assert latest_checkpoint(out).name == "step_00000018"
    assert any(d.name.startswith(".step_00000020") for d in (out / "checkpoints").iterdir())
    # 4. Resumed to the end.
    _ok(_train(out, env, *LONG, "--resume"))

    ref, got = _weights(reference_run / "head.safetensors"), _weights(out / "head.safetensors")
    assert ref.keys() == got.keys()
    for k in ref:
        assert torch.equal(ref[k], got[k]), k
    # Same losses at every logged step, each step logged once, no stale temporary checkpoint.
    def losses(run):
        return [(r["phase"], r["step"], r["loss"], r["loss_iou"], r["loss_cle"]) for r in _rows(run)]

    assert losses(out) == losses(reference_run)
    assert not any(d.name.startswith(".") for d in (out / "checkpoints").iterdir())
    assert [s for s, _ in list_checkpoints(out)] == [18, 20, 24]  # keep_last = 3
    state = load_training_state(latest_checkpoint(out))  # torch.load(weights_only=True)
    assert state["step"] == 24 and "optimizer" in state and state["scheduler"]["last_epoch"] == 4


@pytest.mark.slow
def test_training_lowers_the_validation_loss(reference_run):
    val = [r for r in _rows(reference_run) if r["phase"] == "val"]
    assert [int(r["step"]) for r in val] == [0, 6, 12, 18, 24]  # at start and every epoch
    losses = [float(r["loss"]) for r in val]
    assert losses[-1] < 0.6 * losses[1] and losses[-1] < losses[0]
    summary = json.loads((reference_run / "summary.json").read_text())
    assert summary["validation"]["loss"] == pytest.approx(losses[-1], rel=1e-4)


@pytest.mark.slow
def test_run_folder_contents(reference_run):
    net, card = load_head(reference_run / "head.safetensors")
    assert card["variant"] == "comet" and card["backbone"] == "efficientnet_lite0"
    assert card["training"]["step"] == 24 and card["training"]["config"]["optimizer"]["lr"] == 1e-3
    assert card["data"]["train"][0]["name"] == "synthetic" and card["data"]["train"][0]["sequences"] >= 1
    assert "git_commit" in card and card["metrics"]["validation"]["loss"] > 0
    assert net.config.num_reference_proposals == 7
    resolved = load_train_config(reference_run / "config.toml")
    assert resolved.schedule.epochs == 4
    assert json.loads((reference_run / "config.json").read_text())["optimizer"]["lr"] == 1e-3


@pytest.mark.slow
def test_existing_run_needs_resume_and_the_same_config(reference_run, capsys):
    assert cli(["train", "--config", str(SMOKE), "--output", str(reference_run), *LONG]) == 1
    assert "--resume" in capsys.readouterr().err
    rc = cli(["train", "--config", str(SMOKE), "--output", str(reference_run), "--resume", *LONG, "--set", "optimizer.lr=0.5"])
    assert rc == 1 and "optimizer.lr" in capsys.readouterr().err


@pytest.mark.slow
def test_two_process_ddp_run_ends_with_identical_weights_on_both_ranks(env, tmp_path):
    out = tmp_path / "ddp"
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m"]
    _ok(_train(out, env, launcher=launcher))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["steps"] == 8
    params, states = summary["rank_parameter_sha256"], summary["rank_state_sha256"]
    assert len(params) == 2 and params[0] == params[1]  # DDP kept the parameters in step
    assert states[0] == states[1]
    net, card = load_head(out / "head.safetensors")
    assert card["training"]["world_size"] == 2
    assert all(torch.isfinite(p).all() for p in net.parameters())


# ---------------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------------
def _folder_dataset(root: Path, n_seq: int = 2, n: int = 24, corrupt: tuple[int, ...] = (), absent: bool = False) -> Path:
    for s in range(n_seq):
        img = root / f"seq{s}" / "img"
        img.mkdir(parents=True)
        rng = np.random.default_rng(s)
        bg = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
        rows = []
        for i in range(n):
            x, y = 40 + i, 30 + i // 2
            frame = bg.copy()
            frame[y : y + 12, x : x + 16] = (255, 255, 0)
            path = img / f"{i + 1:06d}.jpg"
            if s == 0 and i in corrupt:
                path.write_bytes(b"\xff\xd8 truncated")
            else:
                cv2.imwrite(str(path), frame)
            rows.append("0,0,0,0" if absent else f"{x},{y},16,12")
        (root / f"seq{s}" / "groundtruth.txt").write_text("\n".join(rows) + "\n")
    return root


_TINY = {
    "model": {"backbone": "efficientnet_lite0"},
    "processing": {"output_size": 64},
    "schedule": {"epochs": 1, "batch_size": 2, "samples_per_epoch": 6},
    "checkpoint": {"every_iterations": 0},
    "logging": {"progress": False, "tensorboard": False, "every_iterations": 1},
    "runtime": {"num_workers": 0, "num_threads": 1},
}


def test_missing_dataset_root_is_named(tmp_path, capsys):
    bad = tmp_path / "no-such-dir"
    rc = cli(["train", "--config", str(SMOKE), "--output", str(tmp_path / "o"),
              "--set", 'data.datasets=[{name = "folder", key = "mine"}]', "--data", f"mine={bad}"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1 and "mine" in err and str(bad) in err and "does not exist" in err
    rc = cli(["train", "--config", str(SMOKE), "--output", str(tmp_path / "o"),
              "--set", 'data.datasets=[{name = "lasot"}]'])  # fmt: skip
    assert rc == 1 and "--data lasot=DIR" in capsys.readouterr().err


def test_a_mistyped_data_key_is_an_error_listing_the_keys_in_use(tmp_path, capsys):
    root = _folder_dataset(tmp_path / "data", n_seq=1)
    rc = cli(["train", "--config", str(SMOKE), "--output", str(tmp_path / "o"),
              "--set", 'data.datasets=[{name = "folder", key = "mine"}]', "--data", f"mien={root}"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1 and "'mien'" in err and "mine=DIR" in err and not (tmp_path / "o").exists()


def test_unwritable_train_output_is_one_line(tmp_path, capsys):
    a_file = tmp_path / "f"
    a_file.write_text("x")
    rc = cli(["train", "--config", str(SMOKE), "--output", str(a_file / "run")])
    err = capsys.readouterr().err
    assert rc == 1 and "is a file, not a folder" in err and "Traceback" not in err


def test_bad_config_key_or_type_is_named(tmp_path, capsys):
    assert cli(["train", "--config", str(SMOKE), "--output", str(tmp_path / "o"), "--set", "processing.T3=0.5"]) == 1
    assert "'T3'" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(SMOKE.read_text().replace("batch_size = 4\nsamples_per_epoch", 'batch_size = "four"\nsamples_per_epoch'))
    assert cli(["train", "--config", str(bad), "--output", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "schedule.batch_size" in err and str(bad) in err


def test_empty_sequence_folder_is_an_error_naming_it(tmp_path, capsys):
    root = _folder_dataset(tmp_path / "data", n_seq=1)
    (root / "hollow" / "img").mkdir(parents=True)
    (root / "hollow" / "groundtruth.txt").write_text("")
    rc = cli(["train", "--config", str(SMOKE), "--output", str(tmp_path / "o"),
              "--set", 'data.datasets=[{name = "folder", key = "mine"}]', "--data", f"mine={root}"])  # fmt: skip
    assert rc == 1 and "hollow" in capsys.readouterr().err


def test_dataset_without_visible_targets_is_an_error_naming_it(tmp_path):
    root = _folder_dataset(tmp_path / "data", n_seq=2, absent=True)
    cfg = load_train_config(data={**_TINY, "data": {"datasets": [{"name": "folder", "key": "blind", "root": str(root)}]}})
    with pytest.raises(ValueError, match="'blind'.*none of its 2 sequences"):
        train(cfg, tmp_path / "o")


def test_undecodable_frames_are_skipped_counted_and_training_finishes(tmp_path, caplog, monkeypatch):
    monkeypatch.setenv("COMET_TRACKER_CACHE", str(tmp_path / "cache"))
    root = _folder_dataset(tmp_path / "data", n_seq=1, corrupt=tuple(range(0, 24, 2)))
    cfg = load_train_config(data={**_TINY, "data": {"datasets": [{"name": "folder", "key": "mine", "root": str(root)}]}})
    with caplog.at_level(logging.WARNING, logger="comet_tracker.train"):
        result = train(cfg, tmp_path / "o")
    assert result.steps == 3
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["skipped_frames"] > 0
    assert any("unreadable frame" in r.getMessage() for r in caplog.records)
    assert int(_rows(tmp_path / "o")[-1]["skipped_frames"]) == summary["skipped_frames"]


@pytest.mark.parametrize("variant", ["A2", "atom"])
def test_variants_without_reference_proposals_or_cle_head_train(variant, tmp_path, monkeypatch):
    monkeypatch.setenv("COMET_TRACKER_CACHE", str(tmp_path / "cache"))
    root = _folder_dataset(tmp_path / "data", n_seq=1)
    raw = {**_TINY, "model": {"backbone": "efficientnet_lite0", "variant": variant},
           "schedule": {"epochs": 1, "batch_size": 2, "samples_per_epoch": 2},
           "data": {"datasets": [{"name": "folder", "key": "mine", "root": str(root)}]}}  # fmt: skip
    result = train(load_train_config(data=raw), tmp_path / "o")
    assert result.steps == 1 and set(result.metrics["train"]) == {"loss", "iou"}
    net, card = load_head(result.head)
    assert card["variant"] == variant and net.config.num_reference_proposals == 0


@pytest.mark.slow
def test_a_sigterm_to_the_whole_process_group_stops_with_a_checkpoint(reference_run, env, tmp_path):
    # Job schedulers signal every process of a job: the DataLoader workers die with the main process's
    # stop request, and the run must still stop as asked (exit 128 + 15, a checkpoint of its last step).
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "comet_tracker", "train", "--config", str(SMOKE), "--output", str(out), *LONG]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 300
    while latest_checkpoint(out) is None and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, "the run ended before its first checkpoint"
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert "SIGTERM" in err
    _ok(_train(out, env, *LONG, "--resume"))
    ref, got = _weights(reference_run / "head.safetensors"), _weights(out / "head.safetensors")
    for k in ref:
        assert torch.equal(ref[k], got[k]), k


def test_a_dead_worker_reported_before_the_stop_signal_still_stops_the_run():
    """The race behind a group SIGTERM: torch reports the killed worker before this process's own
    SIGTERM handler has run. The run waits for that signal (a real one here, sent by a timer) and
    stops as asked; an error that is not a dead worker is not waited on."""
    import threading
    import time
    from types import SimpleNamespace

    from comet_tracker.train.stopping import StopRequest
    from comet_tracker.train.trainer import _Run

    with StopRequest() as stop:
        run = SimpleNamespace(stop=stop)
        threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGTERM)).start()
        worker = RuntimeError("DataLoader worker (pid 123) is killed by signal: Terminated. ")
        assert _Run._stop_follows(run, worker, wait_s=10.0)
        assert stop.signum == signal.SIGTERM
    with StopRequest() as stop:
        t0 = time.monotonic()
        assert not _Run._stop_follows(SimpleNamespace(stop=stop), RuntimeError("training loss became nan"), wait_s=10.0)
        assert not _Run._stop_follows(SimpleNamespace(stop=stop), EOFError(), wait_s=0.2)
        assert time.monotonic() - t0 < 5.0 and stop.signum is None


def test_a_stopped_run_shuts_its_workers_down_before_the_signal_handlers_are_restored(tmp_path, monkeypatch):
    """A group SIGTERM kills the workers; torch's SIGCHLD handler, once restored, would report them
    (or the shutdown's own ends) as a "worker killed" error in place of the stop. So the loaders are
    closed while the stop's default SIGCHLD still holds, and the handlers come back only after."""
    from comet_tracker.train import trainer as trainer_mod
    from comet_tracker.train.stopping import TrainingInterrupted

    monkeypatch.setenv("COMET_TRACKER_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv(KILL_ENV, "1:term")
    root = _folder_dataset(tmp_path / "data", n_seq=1)
    cfg = load_train_config(data={**_TINY, "data": {"datasets": [{"name": "folder", "key": "mine", "root": str(root)}]}})
    seen = []
    original = trainer_mod._Run.close

    def close(self):
        seen.append(signal.getsignal(signal.SIGCHLD))
        original(self)

    def torch_like_handler(signum, frame):  # stands for torch's SIGCHLD handler of a multi-worker loader
        pass

    monkeypatch.setattr(trainer_mod._Run, "close", close)
    previous = signal.signal(signal.SIGCHLD, torch_like_handler)
    try:
        with pytest.raises(TrainingInterrupted):
            train(cfg, tmp_path / "o")
        assert seen == [signal.SIG_DFL]
        assert signal.getsignal(signal.SIGCHLD) is torch_like_handler
    finally:
        signal.signal(signal.SIGCHLD, previous)
