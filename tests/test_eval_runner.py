"""``comet-tracker eval``: files, resumption, failure isolation, repeated runs, metrics.json.

The trackers defined here are test helpers (not shipped): they stand in for COMET where a behaviour
is needed that a real tracker shows only rarely (an exception on one sequence, a dying process,
run-to-run randomness). Tracking itself is exercised with the real OpenCV CSRT.
"""
from __future__ import annotations

import csv
import functools
import io
import json
import os
import time

import cv2
import numpy as np
import pytest

from comet_tracker.cli import main
from comet_tracker.data import load_dataset
from comet_tracker.eval.metrics import SIZE_ERROR_KEYS, SizeErrors, frame_errors, mean_size_errors, size_errors
from comet_tracker.eval.peers import create_peer
from comet_tracker.eval.report import metrics_dict, score_tracker
from comet_tracker.eval.results import TrackOutput, read_boxes
from comet_tracker.eval.runner import auc_spread, evaluate, resolve_tracker, size_summary_line

FRAMES = 8
RATE_KEYS = ("precision", "norm_precision", "success_rate", "auc")


# --------------------------------------------------------------------------------------------------
# test helpers
# --------------------------------------------------------------------------------------------------
class StillTracker:
    """Test helper: reports the init box on every frame, plus Gaussian noise when ``noise > 0``, with its
    width and height multiplied by ``scale`` (a tracker whose box is too small or too large)."""

    def __init__(self, noise: float = 0.0, crash_x: float | None = None, die_x: float | None = None,
                 scale: float = 1.0):
        self.noise, self.crash_x, self.die_x, self.scale = noise, crash_x, die_x, scale

    def initialize(self, image, box):
        self.box = np.asarray(box, dtype=float)
        if self.die_x is not None and self.box[0] == self.die_x:
            os._exit(3)  # a hard crash (as a segfault in native code would be)

    def track(self, image):
        if self.crash_x is not None and self.box[0] == self.crash_x:
            raise RuntimeError("test tracker crash")
        b = self.box + (np.random.normal(0, self.noise, 4) if self.noise else 0.0)
        b[2:] = np.maximum(b[2:], 1.0) * self.scale
        return TrackOutput(b, 1.0, "tracked")


class SlowStartTracker(StillTracker):
    """Test helper: the first instance of the process takes 0.3 s to build and 0.2 s on its first
    ``initialize`` (as a model load and an ONNX session's first run do); later ones are fast."""

    started = False

    def __init__(self):
        super().__init__()
        self.first = not SlowStartTracker.started
        SlowStartTracker.started = True
        if self.first:
            time.sleep(0.3)

    def initialize(self, image, box):
        if self.first:
            time.sleep(0.2)
        super().initialize(image, box)


def _write_sequence(root, name, x0, y0, dx, dy, seed):
    rng = np.random.default_rng(seed)
    background = rng.integers(60, 120, (72, 96, 3)).astype(np.uint8)
    texture = rng.integers(0, 255, (14, 14, 3)).astype(np.uint8)
    texture[3:11, 3:11] = (230, 40, 40)
    img = root / name / "img"
    img.mkdir(parents=True)
    rows = []
    for i in range(FRAMES):
        x, y = x0 + dx * i, y0 + dy * i
        f = background.copy()
        f[y:y + 14, x:x + 14] = texture
        cv2.imwrite(str(img / f"{i + 1:06d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        rows.append(f"{x},{y},14,14")
    (root / name / "groundtruth.txt").write_text("\n".join(rows) + "\n")


@pytest.fixture
def folder_data(tmp_path):
    """Three 8-frame moving-square sequences in the folder layout (distinct init x: 10, 20, 30)."""
    root = tmp_path / "data"
    _write_sequence(root, "a", 10, 10, 2, 1, 0)
    _write_sequence(root, "b", 20, 30, -1, 1, 1)
    _write_sequence(root, "c", 30, 20, 1, -1, 2)
    return root


def _eval(root, out, *extra, tracker="csrt"):
    return main(["eval", "--dataset", "folder", "--root", str(root), "--tracker", tracker,
                 "--output", str(out), "--threads", "1", *extra])


# --------------------------------------------------------------------------------------------------
# tests
# --------------------------------------------------------------------------------------------------
def test_cli_eval_csrt_writes_results_metrics_and_resumes(folder_data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _eval(folder_data, out) == 0
    d = out / "csrt"
    for name in "abc":
        rows = (d / f"{name}.txt").read_text().splitlines()
        assert len(rows) == FRAMES
        gt0 = (folder_data / name / "groundtruth.txt").read_text().splitlines()[0]
        assert rows[0] == ",".join(f"{float(v):.2f}" for v in gt0.split(","))  # row 0 = init box
        assert all(len(r.split(",")) == 4 for r in rows)
        times = (d / f"{name}_time.txt").read_text().split()
        assert len(times) == FRAMES and all(float(t) > 0 for t in times)
    m = json.loads((d / "metrics.json").read_text())
    assert m["tracker"] == "csrt" and m["dataset"] == "folder"
    assert set(m["sequences"]) == {"a", "b", "c"}
    for block in [m["overall"], *m["sequences"].values()]:
        assert all(0.0 <= block[k] <= 1.0 for k in RATE_KEYS)
        assert block["fps"] > 0 and block["init_ms"] > 0
    assert m["overall"]["frames"] == 3 * FRAMES
    # CSRT's start-up (building the first one, its first frames) is recorded apart from the frames
    assert m["overall"]["startup_s"] > 0
    assert json.loads((d / "startup.json").read_text())["processes"][0]["where"] == "in-process"
    assert m["overall"]["precision"] > 0.9  # CSRT follows the squares
    settings = json.loads((d / "settings.json").read_text())
    assert settings["tracker"] == "csrt" and settings["dataset"] == "folder" and settings["runs"] == 1
    assert {"comet_tracker", "opencv", "numpy", "python"} <= set(settings["versions"])
    assert (d / "success.png").is_file() and (d / "precision.png").is_file()
    first = capsys.readouterr().out
    assert first.count("frames,") == 3 and "P@20" in first
    # box-size errors: in metrics.json (per sequence and overall) and in the printed summary
    for block in [m["overall"], *m["sequences"].values()]:
        assert all(block[k] is not None and np.isfinite(block[k]) for k in SIZE_ERROR_KEYS)
        assert block["size_log_area_p90"] >= block["size_log_area_median"] >= 0.0
    direct = [size_errors(frame_errors(read_boxes(d / f"{n}.txt"),
                                       read_boxes(folder_data / n / "groundtruth.txt"))) for n in "abc"]
    for n, e in zip("abc", direct):
        assert m["sequences"][n]["size_log_area_median"] == pytest.approx(e.log_area_median)
        assert m["sequences"][n]["size_frames"] == FRAMES
    assert m["overall"]["size_log_area_bias"] == pytest.approx(mean_size_errors(direct).log_area_bias)
    assert m["overall"]["size_sequences"] == 3 and m["overall"]["size_skipped_sequences"] == 0
    size_line = next(line for line in first.splitlines() if line.startswith("csrt box size:"))
    assert "|log area ratio| median" in size_line and "bias" in size_line and "(3 sequences)" in size_line

    # Re-run: every sequence is skipped and nothing is rewritten.
    stamp = {p.name: p.stat().st_mtime_ns for p in d.glob("*.txt")}
    assert _eval(folder_data, out) == 0
    assert capsys.readouterr().out.count("finished earlier, skipped") == 3
    assert {p.name: p.stat().st_mtime_ns for p in d.glob("*.txt")} == stamp

    # A truncated result (e.g. written by another tool and cut short) and a stray temporary file from a
    # killed run: only that sequence is tracked again.
    (d / "b.txt").write_text("\n".join((d / "b.txt").read_text().splitlines()[:5]) + "\n")
    (d / ".c.txt.x1y2.tmp").write_text("1,2,3,4\n")
    assert _eval(folder_data, out) == 0
    printed = capsys.readouterr().out
    assert printed.count("finished earlier, skipped") == 2 and f"b: {FRAMES} frames" in printed
    assert len(read_boxes(d / "b.txt")) == FRAMES


def test_cli_eval_selected_sequences_and_bad_flags(folder_data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _eval(folder_data, out, "--sequences", "a,c", tracker="kcf") == 0
    assert sorted(p.name for p in (out / "kcf").glob("?.txt")) == ["a.txt", "c.txt"]
    assert _eval(folder_data, out, "--sequences", "zz", tracker="kcf") == 1
    assert "zz" in capsys.readouterr().err
    assert _eval(tmp_path / "nowhere", out) == 1
    assert "dataset root not found" in capsys.readouterr().err
    assert main(["eval", "--dataset", "folder", "--root", str(folder_data), "--tracker", "nano",
                 "--output", str(out)]) == 1
    assert "--peer-models" in capsys.readouterr().err


def test_cli_eval_refuses_a_folder_of_other_settings(folder_data, tmp_path, capsys):
    out = tmp_path / "out"
    (out / "kcf").mkdir(parents=True)
    (out / "kcf" / "settings.json").write_text(json.dumps({"tracker": "kcf", "model": "x", "dataset": "folder"}))
    (out / "kcf" / "a.txt").write_text("10,10,14,14\n" * FRAMES)
    assert _eval(folder_data, out, tracker="kcf") == 1
    assert "already holds results" in capsys.readouterr().err
    # the same folder without results blocks nothing: its settings.json is simply rewritten
    (out / "kcf" / "a.txt").unlink()
    assert _eval(folder_data, out, tracker="kcf") == 0
    assert json.loads((out / "kcf" / "settings.json").read_text())["model"] is None


def test_an_invalid_flag_writes_nothing_and_blocks_nothing(folder_data, tmp_path, capsys):
    out = tmp_path / "out"
    for flags, msg in ((["--runs", "0"], "--runs"), (["--workers", "0"], "--workers"), (["--threads", "0"], "--threads")):
        args = ["eval", "--dataset", "folder", "--root", str(folder_data), "--tracker", "kcf", "--output", str(out), *flags]
        assert main(args) == 1
        assert msg in capsys.readouterr().err
        assert not out.exists()  # nothing written, not even the folder
    assert _eval(folder_data, out, tracker="kcf") == 0


def test_unwritable_output_is_one_line_before_any_model_load(folder_data, tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for output, msg in ((a_file, "exists and is not a folder"), (a_file / "sub", "is a file, not a folder")):
        assert main(["eval", "--dataset", "folder", "--root", str(folder_data), "--tracker", "comet-lite0",
                     "--output", str(output)]) == 1
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and err.count("\n") == 1
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            assert _eval(folder_data, ro / "out", tracker="kcf") == 1
            assert "not writable" in capsys.readouterr().err
        finally:
            ro.chmod(0o755)


def test_resume_against_another_root_with_the_same_names_is_refused(folder_data, tmp_path, capsys):
    """Same sequence names and lengths, other ground truth and frames: never 'finished earlier'."""
    out = tmp_path / "out"
    assert _eval(folder_data, out, tracker="kcf") == 0
    other = tmp_path / "other"
    _write_sequence(other, "a", 40, 30, -2, 0, 7)
    _write_sequence(other, "b", 50, 20, 1, 2, 8)
    _write_sequence(other, "c", 12, 40, 3, -1, 9)
    capsys.readouterr()
    assert _eval(other, out, tracker="kcf") == 1
    err = capsys.readouterr().err
    assert "made on other data" in err and "a, b, c" in err
    # report refuses the same way, naming the root the results were made on
    rc = main(["report", "--results", str(out), "--dataset", "folder", "--root", str(other)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "made on other data" in err and str(folder_data.resolve()) in err
    # the right root is still accepted, by both
    assert _eval(folder_data, out, tracker="kcf") == 0
    assert capsys.readouterr().out.count("finished earlier, skipped") == 3
    assert main(["report", "--results", str(out), "--dataset", "folder", "--root", str(folder_data)]) == 0
    digests = json.loads((out / "kcf" / "settings.json").read_text())["sequence_digests"]
    assert set(digests) == {"a", "b", "c"} and len(set(digests.values())) == 3
    # a copy of the dataset elsewhere (moved, same content) is the same data
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(folder_data, copy)
    assert _eval(copy, out, tracker="kcf") == 0


@pytest.mark.parametrize("damage", ["empty_gt", "text_gt", "no_img"])
def test_one_unreadable_sequence_never_sinks_the_others(folder_data, tmp_path, capsys, damage):
    seq = folder_data / "b"
    if damage == "empty_gt":
        (seq / "groundtruth.txt").write_text("")
    elif damage == "text_gt":
        (seq / "groundtruth.txt").write_text("this is not\na ground truth\n")
    else:
        import shutil

        shutil.rmtree(seq / "img")
    out = tmp_path / "out"
    assert _eval(folder_data, out, tracker="kcf") == 1
    err = capsys.readouterr().err
    assert "b cannot be read" in err and "could not be read and were not evaluated" in err
    m = json.loads((out / "kcf" / "metrics.json").read_text())
    assert set(m["sequences"]) == {"a", "c"} and m["failed_sequences"] == ["b"]
    settings = json.loads((out / "kcf" / "settings.json").read_text())
    assert list(settings["broken_sequences"]) == ["b"]
    assert (out / "kcf" / "a.txt").is_file() and (out / "kcf" / "c.txt").is_file()
    # report: scores the others, lists the broken one, exits non-zero
    assert main(["report", "--results", str(out), "--dataset", "folder", "--root", str(folder_data)]) == 1
    assert "b cannot be read" in capsys.readouterr().err


def test_cli_eval_failed_sequence_exits_nonzero_and_keeps_others(folder_data, tmp_path, capsys):
    gt = folder_data / "b" / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    gt.write_text("\n".join(["nan,nan,nan,nan"] + lines[1:]) + "\n")  # no init box for b
    out = tmp_path / "out"
    assert _eval(folder_data, out, tracker="kcf") == 1
    err = capsys.readouterr().err
    assert "1 of 3 sequence runs failed" in err and "b run 1" in err and "no valid ground-truth box" in err
    m = json.loads((out / "kcf" / "metrics.json").read_text())
    assert set(m["sequences"]) == {"a", "c"} and m["failed_sequences"] == ["b"]
    assert not (out / "kcf" / "b.txt").exists()


def test_exception_on_one_sequence_does_not_lose_the_others(folder_data, tmp_path):
    seqs = load_dataset("folder", folder_data)
    lines = []
    run = evaluate(seqs, functools.partial(StillTracker, crash_x=20.0), tmp_path / "out", tracker_name="crashy",
                   progress=lines.append)
    status = {o.sequence: o for o in run.outcomes}
    assert status["a"].ok and status["c"].ok and not status["b"].ok
    assert "RuntimeError: test tracker crash" in status["b"].error and "Traceback" in status["b"].detail
    assert (tmp_path / "out" / "crashy" / "a.txt").is_file() and not (tmp_path / "out" / "crashy" / "b.txt").exists()
    assert any("b: FAILED" in line for line in lines)
    assert run.finished_sequences == ["a", "c"]


def test_start_up_is_timed_once_and_apart_from_the_frames(folder_data, tmp_path):
    seqs = load_dataset("folder", folder_data)
    SlowStartTracker.started = False
    out = tmp_path / "out"
    run = evaluate(seqs, SlowStartTracker, out, tracker_name="slowstart", progress=None)
    assert all(o.ok for o in run.outcomes)
    # the first task paid the 0.5 s start-up, outside its timed frames; the others paid none
    assert run.outcomes[0].startup_s >= 0.5 and all(o.startup_s == 0.0 for o in run.outcomes[1:])
    d = out / "slowstart"
    for name in "abc":
        times = [float(t) for t in (d / f"{name}_time.txt").read_text().split()]
        assert max(times) < 0.2, (name, times)
    doc = json.loads((d / "startup.json").read_text())
    assert len(doc["processes"]) == 1 and doc["processes"][0]["seconds"] >= 0.5
    score = score_tracker(d, seqs)
    assert score.startup_s >= 0.5 and score.init_ms is not None and score.init_ms < 200
    assert score.fps is not None and score.fps > 5  # the slow start is not in the frame rate
    # a second evaluation in the same process (a resumed or extended run) has nothing left to start
    run2 = evaluate(seqs, SlowStartTracker, tmp_path / "out2", tracker_name="slowstart", progress=None)
    assert all(o.startup_s == 0.0 for o in run2.outcomes)
    assert not (tmp_path / "out2" / "slowstart" / "startup.json").exists()


@pytest.mark.slow
def test_parallel_workers_survive_a_dying_process(folder_data, tmp_path):
    seqs = load_dataset("folder", folder_data)
    factory = functools.partial(StillTracker, die_x=20.0)
    run = evaluate(seqs, factory, tmp_path / "out", tracker_name="dying", workers=2, threads=1, progress=None)
    status = {o.sequence: o for o in run.outcomes}
    assert status["a"].ok and status["c"].ok
    assert not status["b"].ok and "worker process died (exit code 3)" in status["b"].error
    d = tmp_path / "out" / "dying"
    assert (d / "a.txt").is_file() and (d / "c.txt").is_file() and not (d / "b.txt").exists()


def test_repeated_runs_of_a_stochastic_tracker(folder_data, tmp_path):
    seqs = load_dataset("folder", folder_data, sequences=["a", "b"])
    factory = functools.partial(StillTracker, noise=2.0)
    out = tmp_path / "out"
    run = evaluate(seqs, factory, out, tracker_name="noisy", runs=2, progress=None)
    assert len(run.outcomes) == 4 and all(o.ok for o in run.outcomes)
    d = out / "noisy"
    r1, r2 = read_boxes(d / "a" / "a_001.txt"), read_boxes(d / "a" / "a_002.txt")
    assert (d / "a" / "a_001_time.txt").is_file()
    assert not np.array_equal(r1, r2)  # the runs differ ...
    (d / "a" / "a_002.txt").unlink()
    evaluate(seqs, factory, out, tracker_name="noisy", runs=2, progress=None)
    np.testing.assert_array_equal(read_boxes(d / "a" / "a_002.txt"), r2)  # ... and each is reproducible
    score = score_tracker(d, seqs)
    assert score.sequences["a"].runs == 2


def test_each_run_s_auc_is_that_run_scored_alone_and_their_mean_is_the_auc(folder_data, tmp_path):
    seqs = load_dataset("folder", folder_data, sequences=["a", "b"])
    out = tmp_path / "out"
    evaluate(seqs, functools.partial(StillTracker, noise=6.0), out, tracker_name="noisy", runs=3, progress=None)
    score = score_tracker(out / "noisy", seqs)
    alone = []
    for k in (1, 2, 3):  # each run as a tracker of its own (one result file per sequence)
        d = tmp_path / f"run{k}" / "noisy"
        d.mkdir(parents=True)
        for name in ("a", "b"):
            (d / f"{name}.txt").write_bytes((out / "noisy" / name / f"{name}_{k:03d}.txt").read_bytes())
        alone.append(score_tracker(d, seqs).overall.auc)
    np.testing.assert_allclose(score.run_auc, alone, atol=1e-12)
    assert len(set(np.round(alone, 6))) > 1  # the noisy runs differ
    assert np.mean(score.run_auc) == pytest.approx(score.overall.auc, abs=1e-12)
    m = metrics_dict(score)["overall"]
    assert m["auc_runs"] == pytest.approx(alone) and m["auc_run_sd"] == pytest.approx(np.std(alone, ddof=1))
    seq_a = metrics_dict(score)["sequences"]["a"]
    assert len(seq_a["auc_runs"]) == 3 and np.mean(seq_a["auc_runs"]) == pytest.approx(seq_a["auc"])
    line = auc_spread(score.run_auc)
    assert line == f" (runs {min(alone):.3f}-{max(alone):.3f}, sd {np.std(alone, ddof=1):.3f})"
    assert auc_spread([0.5]) == "" and metrics_dict(score_tracker(tmp_path / "run1" / "noisy", seqs))["overall"]["auc_run_sd"] is None
    # report's overall table and overall.csv carry the runs and their spread
    assert main(["report", "--results", str(out), "--dataset", "folder", "--root", str(folder_data),
                 "--sequences", "a,b"]) == 0
    row = next(csv.DictReader(io.StringIO((out / "overall.csv").read_text())))
    assert row["runs"] == "3" and float(row["auc_run_sd"]) == pytest.approx(np.std(alone, ddof=1), abs=1e-6)
    assert f"3 (AUC sd {100 * np.std(alone, ddof=1):.1f})" in (out / "report.md").read_text()


def test_deterministic_tracker_runs_once(folder_data, tmp_path):
    seqs = load_dataset("folder", folder_data, sequences=["a"])
    name, spec = resolve_tracker("KCF")
    assert name == "kcf" and spec.deterministic
    lines = []
    run = evaluate(seqs, spec, tmp_path / "out", tracker_name=name, runs=3, progress=lines.append)
    assert len(run.outcomes) == 1
    assert (tmp_path / "out" / "kcf" / "a.txt").is_file()
    assert "deterministic" in lines[0]


def test_resolve_tracker_names():
    assert resolve_tracker("comet-lite0")[0] == "comet-lite0"
    name, spec = resolve_tracker("runs/exp1/checkpoint_0040.safetensors")
    assert name == "checkpoint_0040" and spec.kind == "comet" and not spec.deterministic
    assert resolve_tracker("comet", model="runs/x.safetensors")[1].name == "runs/x.safetensors"
    with pytest.raises(ValueError, match="^model applies"):  # a Python caller passed model=
        resolve_tracker("kcf", model="comet-r50")
    with pytest.raises(ValueError, match="^--model applies"):  # the CLI names its flag
        resolve_tracker("kcf", model="comet-r50", labels={"model": "--model"})
    with pytest.raises(ValueError):
        evaluate([], create_peer, "x", tracker_name="x", runs=0)


@pytest.mark.slow
def test_runs_of_the_comet_family_tracker_use_distinct_seeds(folder_data, tmp_path):
    # The real ATOM-style tracker through load_tracker, classifier only (no trained head needed).
    from comet_tracker.eval.runner import TrackerSpec

    seqs = load_dataset("folder", folder_data, sequences=["a"])
    spec = TrackerSpec("comet", "comet-lite0", overrides=(("use_iou_net", False),))
    assert not spec.deterministic and dict(spec.for_run(2).overrides)["seed"] == 2
    run = evaluate(seqs, spec, tmp_path / "out", tracker_name="cls", runs=2, progress=None)
    assert all(o.ok for o in run.outcomes), [o.error for o in run.outcomes]
    d = tmp_path / "out" / "cls"
    assert not np.array_equal(read_boxes(d / "a" / "a_001.txt"), read_boxes(d / "a" / "a_002.txt"))
    assert score_tracker(d, seqs).overall.precision_score > 0.9
    # a seed override is the first run's seed (a replicate with other draws), not dropped: seed=1's
    # run 1 is the default's run 2
    shifted = TrackerSpec("comet", "comet-lite0", overrides=(("use_iou_net", False), ("seed", 1)))
    assert shifted.base_seed == 1 and spec.base_seed == 0
    evaluate(seqs, shifted, tmp_path / "out1", tracker_name="cls", runs=1, progress=None)
    np.testing.assert_array_equal(read_boxes(tmp_path / "out1" / "cls" / "a.txt"), read_boxes(d / "a" / "a_002.txt"))


def test_more_runs_extend_a_folder_and_keep_the_finished_ones(folder_data, tmp_path, capsys):
    """``--runs`` raised on a folder of the same settings adds the missing runs (run k repeats exactly,
    its seed is the k-th); a single run's files move to the numbered layout first. Fewer runs are refused."""
    out = tmp_path / "out"
    args = ["--sequences", "a", "--set", "use_iou_net=false"]
    assert _eval(folder_data, out, *args, tracker="comet-lite0") == 0  # one run: a.txt
    d = out / "comet-lite0"
    first = (d / "a.txt").read_bytes()
    assert (d / "a_state.txt").is_file()
    assert _eval(folder_data, out, *args, "--runs", "2", tracker="comet-lite0") == 0
    assert not (d / "a.txt").exists() and (d / "a" / "a_001.txt").read_bytes() == first
    assert (d / "a" / "a_001_state.txt").is_file() and (d / "a" / "a_001_time.txt").is_file()
    second = (d / "a" / "a_002.txt").read_bytes()
    stamps = [os.stat(d / "a" / f"a_00{k}.txt").st_mtime_ns for k in (1, 2)]
    assert _eval(folder_data, out, *args, "--runs", "3", tracker="comet-lite0") == 0
    assert [os.stat(d / "a" / f"a_00{k}.txt").st_mtime_ns for k in (1, 2)] == stamps  # not run again
    assert (d / "a" / "a_001.txt").read_bytes() == first and (d / "a" / "a_002.txt").read_bytes() == second
    settings = json.loads((d / "settings.json").read_text())
    assert settings["runs"] == 3 and settings["seeds"] == [0, 1, 2]
    assert len(json.loads((d / "metrics.json").read_text())["overall"]["auc_runs"]) == 3
    # a fresh 3-run evaluation gives the same files: extending changed nothing
    fresh = tmp_path / "fresh"
    assert _eval(folder_data, fresh, *args, "--runs", "3", tracker="comet-lite0") == 0
    for k in (1, 2, 3):
        assert (fresh / "comet-lite0" / "a" / f"a_{k:03d}.txt").read_bytes() == (d / "a" / f"a_{k:03d}.txt").read_bytes()
    capsys.readouterr()
    assert _eval(folder_data, out, *args, "--runs", "2", tracker="comet-lite0") == 1
    assert "fewer cannot" in capsys.readouterr().err
    # other seeds are other runs: a shifted seed does not extend
    assert _eval(folder_data, out, *args, "--runs", "4", "--set", "seed=5", tracker="comet-lite0") == 1


def test_cli_eval_set_overrides_reach_the_tracker_and_are_recorded(folder_data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _eval(folder_data, out, "--sequences", "a", "--set", "use_iou_net=false",
                 "--set", "lost_motion_model=constant_velocity", tracker="comet-lite0") == 0
    d = out / "comet-lite0"
    settings = json.loads((d / "settings.json").read_text())
    assert settings["overrides"] == {"use_iou_net": False, "lost_motion_model": "constant_velocity"}
    resolved = json.loads((d / "tracker_config.json").read_text())
    assert resolved["algorithm"]["use_iou_net"] is False and resolved["extensions"]["lost_motion_model"] == "constant_velocity"
    assert settings["seeds"] == [0]
    assert _eval(folder_data, tmp_path / "o4", "--sequences", "a", "--set", "use_iou_net=false", "--set", "seed=3",
                 "--runs", "2", tracker="comet-lite0") == 0
    assert json.loads((tmp_path / "o4" / "comet-lite0" / "settings.json").read_text())["seeds"] == [3, 4]
    capsys.readouterr()
    # other overrides into the same folder would mix results: refused
    assert _eval(folder_data, out, "--sequences", "a", "--set", "use_iou_net=false", tracker="comet-lite0") == 1
    assert "already holds results" in capsys.readouterr().err
    # the same overrides by grouped path (flat names are their aliases) resume the folder
    assert _eval(folder_data, out, "--sequences", "a", "--set", "algorithm.use_iou_net=false",
                 "--set", "extensions.lost_motion_model=constant_velocity", tracker="comet-lite0") == 0
    capsys.readouterr()
    # a misspelt field and an OpenCV peer are clear errors
    assert _eval(folder_data, tmp_path / "o2", "--set", "lost_motion=none", "--set", "use_iou_net=false",
                 tracker="comet-lite0") == 1
    assert "lost_motion" in capsys.readouterr().err
    assert _eval(folder_data, tmp_path / "o3", "--set", "seed=1") == 1
    assert "COMET-family" in capsys.readouterr().err


def test_shrinking_tracker_shows_in_the_size_errors(folder_data, tmp_path):
    seqs = load_dataset("folder", folder_data)
    factory = functools.partial(StillTracker, scale=0.5)  # w and h halved: a quarter of the area
    run = evaluate(seqs, factory, tmp_path / "out", tracker_name="shrink", progress=None)
    assert all(o.ok for o in run.outcomes)
    score = score_tracker(tmp_path / "out" / "shrink", seqs)
    log4 = float(np.log(4.0))
    for q in score.sequences.values():
        # frame 0 is the init box (error 0), frames 1..7 have a quarter of the GT area: median = log 4
        assert q.size.frames == FRAMES
        assert q.size.log_area_median == pytest.approx(log4)
        assert q.size.log_area_bias == pytest.approx(-log4)
        assert q.size.aspect_median == pytest.approx(0.0)
    assert score.size.log_area_bias == pytest.approx(-log4)
    line = size_summary_line("shrink", score.size)
    assert "median 1.386 (x4.00)" in line and "bias -1.386 (area x0.25, too small)" in line
    assert "(3 sequences)" in line


def test_size_summary_line_counts_skipped_sequences_and_never_prints_nan():
    log2 = float(np.log(2.0))
    z = SizeErrors(log2, 2 * log2, log2, 0.0, frames=30, invalid_frames=4, items=2, skipped=1)
    line = size_summary_line("t", z)
    assert line.startswith("t box size: |log area ratio| median 0.693 (x2.00) p90 1.386 (x4.00)")
    assert "bias +0.693 (area x2.00, too large)" in line and "|log aspect ratio| median 0.000 (x1.00)" in line
    assert "2 sequences, 1 skipped: no usable frame; 4 frames with w or h <= 0 left out" in line
    nothing = SizeErrors(*[float("nan")] * 4, frames=0, invalid_frames=7, items=0, skipped=3)
    line = size_summary_line("t", nothing)
    assert "no frame with a usable predicted and true box" in line and "3 skipped" in line
    assert "nan" not in line.lower()


def test_cli_eval_dataset_option_canvas_is_used_recorded_and_checked(tmp_path, capsys):
    """``--dataset-option canvas=true``: crop sequences are scored as frame canvases in frame pixels,
    the option is recorded in settings.json, a re-run without it is refused, and a bad option is an error."""
    from test_crop_sequences import make_crop_seq

    root = tmp_path / "crops"
    n = 8
    crops = [(i + 1, 100 + 3 * i, 40 + 2 * i, 1.0, 320, 200) for i in range(n)]
    gt = [(30.0, 25.0, 16.0, 14.0)] * n  # the target stays at the crop centre; the crop moves
    make_crop_seq(root, "s", crops, gt, sizes=[(80, 64)])
    out = tmp_path / "out"
    assert _eval(root, out, "--dataset-option", "canvas=true") == 0
    rows = (out / "csrt" / "s.txt").read_text().splitlines()
    assert [float(v) for v in rows[0].split(",")] == [130.0, 65.0, 16.0, 14.0]  # frame pixels
    settings = json.loads((out / "csrt" / "settings.json").read_text())
    assert settings["dataset_options"] == {"canvas": True}
    capsys.readouterr()
    assert _eval(root, out) != 0
    assert "dataset_options {'canvas': True}" in capsys.readouterr().err
    assert _eval(root, tmp_path / "out2", "--dataset-option", "no_such_option=1") != 0
    assert "no_such_option" in capsys.readouterr().err


def test_cli_eval_perturb_scores_the_perturbed_truth_beside_the_clean_one(folder_data, tmp_path, capsys):
    from comet_tracker.eval.perturb import parse_perturbations, perturb_sequence
    from comet_tracker.eval.results import read_states

    out = tmp_path / "out"
    assert _eval(folder_data, out) == 0
    assert _eval(folder_data, out, "--perturb", "camera_shake=6", "--perturb", "occlusion=3") == 0
    d = out / "csrt@camera_shake=6+occlusion=3"
    settings = json.loads((d / "settings.json").read_text())
    assert settings["perturbations"] == "camera_shake=6+occlusion=3"
    m = json.loads((d / "metrics.json").read_text())
    seq = load_dataset("folder", folder_data, sequences=["a"])[0]
    pert = perturb_sequence(seq, parse_perturbations(["occlusion=3", "camera_shake=6"]))
    # row 0 is the perturbed init box, and the metrics are those of the perturbed truth
    np.testing.assert_allclose(read_boxes(d / "a.txt")[0], np.round(pert.boxes[0], 2), atol=0.006)
    assert int(pert.visible.sum()) == FRAMES - 3
    from comet_tracker.eval.metrics import curves_from_errors

    want = curves_from_errors(frame_errors(read_boxes(d / "a.txt"), pert.boxes, pert.visible)).scores()
    against_clean = curves_from_errors(frame_errors(read_boxes(d / "a.txt"), seq.boxes, seq.visible)).scores()
    assert m["sequences"]["a"]["auc"] == pytest.approx(want["auc"]) and want["auc"] != pytest.approx(against_clean["auc"])
    # per-frame states and scores are saved for every result, and the lost state is scored
    for folder in (out / "csrt", d):
        states, scores = read_states(folder / "a_state.txt")
        assert len(states) == FRAMES and states[0] == "init" and scores[0] == 1.0
    lost = json.loads((d / "metrics.json").read_text())["overall"]
    assert lost["state_frames"] == 3 * (FRAMES - 1) and lost["lost_actual_frames"] >= 9  # 3 occluded per sequence
    # report: both rows, and the robustness table pairs them
    capsys.readouterr()
    assert main(["report", "--results", str(out), "--dataset", "folder", "--root", str(folder_data)]) == 0
    printed = capsys.readouterr().out
    assert "Robustness" in printed and "camera_shake=6+occlusion=3" in printed
    md = (out / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| csrt | camera_shake=6+occlusion=3"))
    clean = json.loads((out / "csrt" / "metrics.json").read_text())["overall"]["auc"]
    assert f"{100 * (m['overall']['auc'] - clean):+.1f}" in row
    # a perturbation a sequence cannot take leaves it out, with the reason
    assert _eval(folder_data, out, "--perturb", "occlusion=7") == 1
    err_text = capsys.readouterr().err
    assert "too few to occlude 7" in err_text
    assert _eval(folder_data, out, "--perturb", "occlusion=2.5") == 1  # the CLI's errors name its flag
    assert "--perturb occlusion: expected a whole number of frames" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["eval", "--help"])


# --------------------------------------------------------------------------------------------------
# the Python API: Experiment
# --------------------------------------------------------------------------------------------------
_TIMING_KEYS = {"fps", "init_ms", "startup_s"}


def _without_timings(block):
    if isinstance(block, dict):
        return {k: _without_timings(v) for k, v in block.items() if k not in _TIMING_KEYS}
    return block


def test_experiment_run_gives_the_metrics_and_files_of_the_cli(folder_data, tmp_path, capsys):
    """``Experiment(...).run()`` is ``comet-tracker eval``: same result files, settings and metrics."""
    from comet_tracker.eval import Experiment as Exported
    from comet_tracker.eval.runner import Experiment

    assert Exported is Experiment
    cli_out, py_out = tmp_path / "cli", tmp_path / "py"
    assert _eval(folder_data, cli_out, "--sequences", "a,c", "--perturb", "camera_shake=4") == 0
    cli_printed = capsys.readouterr().out
    result = Experiment(dataset="folder", root=folder_data, tracker="csrt", output=py_out, sequences=["a", "c"],
                        threads=1, perturbations={"camera_shake": 4}).run()
    py_printed = capsys.readouterr().out
    name = "csrt@camera_shake=4"
    assert result.ok and result.name == name and result.folder == py_out / name and not result.broken
    assert [o.sequence for o in result.run.outcomes] == ["a", "c"] and not result.run.failed
    cli_metrics = json.loads((cli_out / name / "metrics.json").read_text())
    assert result.metrics == json.loads((py_out / name / "metrics.json").read_text())
    assert _without_timings(result.metrics) == _without_timings(cli_metrics)
    assert result.score.overall.auc == pytest.approx(cli_metrics["overall"]["auc"])
    for seq in "ac":
        assert (py_out / name / f"{seq}.txt").read_text() == (cli_out / name / f"{seq}.txt").read_text()
    assert sorted(p.name for p in (py_out / name).iterdir()) == sorted(p.name for p in (cli_out / name).iterdir())
    cli_settings = json.loads((cli_out / name / "settings.json").read_text())
    py_settings = json.loads((py_out / name / "settings.json").read_text())
    assert cli_settings["command"][0] == "comet-tracker"  # the CLI's own command line (here: pytest's argv)
    for k in ("command", "started"):
        del cli_settings[k], py_settings[k]
    assert py_settings == cli_settings
    # the same lines, but for the timings and the folders
    assert [line.split(":")[0] for line in py_printed.splitlines()] == [line.split(":")[0] for line in cli_printed.splitlines()]


def test_experiment_errors_name_the_argument_not_the_flag(folder_data, tmp_path):
    from comet_tracker.eval.runner import Experiment

    out = tmp_path / "out"
    base = dict(dataset="folder", root=folder_data, tracker="kcf", output=out)
    for extra, msg in (({"runs": 0}, "^runs: expected an integer"), ({"threads": 0}, "^threads:"),
                       ({"root": tmp_path / "nowhere"}, "^root: dataset root not found"),
                       ({"sequences": ["zz"]}, "zz"), ({"absent": "maybe"}, "^absent: expected one of"),
                       ({"overrides": {"CG_iter": 1}}, "^overrides: TrackerConfig overrides apply"),
                       ({"model": "comet-r50"}, "^model applies"),
                       ({"perturbations": {"occlusion": 50}}, "^perturbations: no sequence can take occlusion=50")):
        with pytest.raises((ValueError, FileNotFoundError), match=msg):
            Experiment(**{**base, **extra}).run()
        assert not out.exists()  # nothing written
    with pytest.raises(ValueError, match="^--runs: expected"):  # the CLI passes its flags as labels
        Experiment(**base, runs=0, labels={"runs": "--runs"}).run()
