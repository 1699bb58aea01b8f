"""``comet-tracker track`` end to end: sources, init boxes, boxes.txt, the annotated video."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch

from comet_tracker.cli import main
from comet_tracker.track.app import format_row, gui_available, parse_box


@pytest.fixture(autouse=True, scope="module")
def _env(tmp_path_factory):
    """One torch thread (shared runners) and a private ONNX export cache for this module."""
    mp = pytest.MonkeyPatch()
    mp.setenv("COMET_TRACKER_CACHE", str(tmp_path_factory.mktemp("onnx-cache")))
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
    mp.undo()


def write_sequence(root, n: int = 30, size: int = 22, seed: int = 0):
    """A folder-format sequence: textured target moving over a smooth textured background."""
    rng = np.random.default_rng(seed)
    H, W = 240, 320
    noise = rng.random((H // 8, W // 8, 3)).astype(np.float32)
    bg = (cv2.resize(noise, (W, H), interpolation=cv2.INTER_CUBIC) * 110 + 60).clip(0, 255).astype(np.uint8)
    tex = np.kron(rng.integers(0, 2, (size // 2 + 1, size // 2 + 1, 1)), np.ones((2, 2, 3)))[:size, :size]
    tex = (tex * 200 + 30).astype(np.uint8)
    (root / "img").mkdir(parents=True)
    rows = []
    for t in range(n):
        x = 60 + 4.0 * (t % 60)  # back to the start every 60 frames (long sequences)
        y = 80 + 12 * math.sin(t / 6)
        xi, yi = int(round(x)), int(round(y))
        img = bg.copy()
        img[yi : yi + size, xi : xi + size] = tex
        cv2.imwrite(str(root / "img" / f"{t + 1:06d}.jpg"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
        rows.append(f"{xi},{yi},{size},{size}")
    (root / "groundtruth.txt").write_text("\n".join(rows) + "\n")
    return np.array([[float(v) for v in r.split(",")] for r in rows])


def read_rows(path):
    rows = [line.split(",") for line in path.read_text().splitlines()]
    boxes = np.array([[float(v) for v in r[:4]] for r in rows])
    scores = np.array([float(r[4]) for r in rows])
    states = [r[5] for r in rows]
    return boxes, scores, states


@pytest.fixture(scope="module")
def heads(tmp_path_factory):
    """Head checkpoints with random weights: one for plumbing, one whose card selects the classifier path."""
    from comet_tracker.models.checkpoint import save_head
    from comet_tracker.models.comet_net import build_network

    d = tmp_path_factory.mktemp("heads")
    torch.manual_seed(0)
    net = build_network("comet", "efficientnet_lite0")
    full = d / "random-comet.safetensors"
    save_head(net, full)
    clf = d / "classifier-only.safetensors"
    save_head(net, clf, card={"tracker": {"use_iou_net": False}})
    return {"full": full, "classifier": clf}


def test_track_follows_a_synthetic_target(tmp_path, heads, capsys):
    gt = write_sequence(tmp_path / "seq")
    out = tmp_path / "out"
    rc = main(["track", str(tmp_path / "seq"), "--model", str(heads["classifier"]), "--output", str(out), "--no-progress", "--video"])
    assert rc == 0
    boxes, scores, states = read_rows(out / "boxes.txt")
    assert boxes.shape == (30, 4)
    np.testing.assert_allclose(boxes[0], gt[0])  # init from the first ground-truth row
    assert scores[0] == 1.0 and set(states) <= {"tracked", "uncertain", "lost"}
    err = np.hypot(*((boxes[:, :2] + boxes[:, 2:] / 2) - (gt[:, :2] + gt[:, 2:] / 2)).T)
    assert np.mean(err[1:] < gt[0, 2]) >= 0.9, err  # centre error below the target size
    assert np.median(err[1:]) < 4.0
    assert states.count("tracked") >= 27
    # every row has two decimals
    first = (out / "boxes.txt").read_text().splitlines()[1].split(",")
    assert all(len(v.split(".")[1]) == 2 for v in first[:5])
    video = cv2.VideoCapture(str(out / "seq.mp4"))
    assert video.isOpened() and int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 30
    assert (int(video.get(cv2.CAP_PROP_FRAME_WIDTH)), int(video.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (320, 240)
    video.release()
    assert "tracked 30 frames" in capsys.readouterr().out


def test_init_flag_max_frames_and_image_folder(tmp_path, heads):
    gt = write_sequence(tmp_path / "seq", n=12)
    out = tmp_path / "o"
    init = ",".join(str(v) for v in gt[0])
    rc = main(["track", str(tmp_path / "seq" / "img"), "--init", init, "--model", str(heads["full"]),
               "--output", str(out), "--max-frames", "6", "--no-progress"])
    assert rc == 0
    boxes, scores, states = read_rows(out / "boxes.txt")
    assert boxes.shape == (6, 4) and np.all(np.isfinite(boxes))
    assert np.all(boxes[:, 2:] >= 1) and np.all(boxes[:, 0] + boxes[:, 2] <= 320.001)


def test_missing_init_box_without_gui_is_a_clear_error(tmp_path, heads, capsys):
    write_sequence(tmp_path / "seq", n=3)
    ok, _ = gui_available()
    if ok:
        pytest.skip("a GUI is available here; the interactive picker would open")
    rc = main(["track", str(tmp_path / "seq" / "img"), "--model", str(heads["full"]), "--output", str(tmp_path / "o"), "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "--init" in err and "picker is unavailable" in err


def test_bad_arguments_are_clear_errors(tmp_path, heads, capsys):
    write_sequence(tmp_path / "seq", n=2)
    for args, msg in (
        (["--init", "1,2,3"], "--init: expected four numbers"),
        (["--init", "1,2,0,4"], "positive W,H"),
        (["--max-frames", "0"], "--max-frames"),
        (["--model", "no-such-model"], "unknown name 'no-such-model'"),
        (["--set", "lost_motion=none"], "lost_motion"),
        (["--set", "velocity_momentum=2"], "velocity_momentum"),
        (["--set", "novalue"], "KEY=VALUE"),
    ):
        rc = main(["track", str(tmp_path / "seq"), "--output", str(tmp_path / "o"), "--no-progress", *args])
        assert rc == 1
        assert msg in capsys.readouterr().err
    rc = main(["track", str(tmp_path / "nothing-here"), "--no-progress", "--model", str(heads["full"])])
    assert rc == 1 and "no such video file" in capsys.readouterr().err


def test_track_on_opencv_sample_video(tmp_path, heads, opencv_data):
    out = tmp_path / "vt"
    rc = main(["track", str(opencv_data / "vtest.avi"), "--init", "384,170,40,110", "--model", str(heads["full"]),
               "--output", str(out), "--max-frames", "10", "--no-progress", "--video"])
    assert rc == 0
    boxes, scores, states = read_rows(out / "boxes.txt")
    assert boxes.shape == (10, 4) and np.all(np.isfinite(boxes)) and np.all(np.isfinite(scores))
    assert (out / "vtest.mp4").stat().st_size > 1000


def test_row_format_and_box_parsing():
    assert format_row(np.array([1.234, 5.0, 10.0, 2.5]), 0.987, "tracked") == "1.23,5.00,10.00,2.50,0.99,tracked"
    np.testing.assert_array_equal(parse_box(" 1, 2.5 ,3,4"), [1, 2.5, 3, 4])
    for bad in ("1,2,3", "a,b,c,d", "1,2,3,nan", "1,2,-3,4"):
        with pytest.raises(ValueError, match="--init"):
            parse_box(bad)


def test_default_model_when_shipped(tmp_path, capsys):
    from comet_tracker.models.zoo import bundled_weight_path

    write_sequence(tmp_path / "seq", n=3)
    rc = main(["track", str(tmp_path / "seq"), "--output", str(tmp_path / "o"), "--no-progress"])
    if bundled_weight_path("comet-lite0.safetensors").is_file():
        assert rc == 0
    else:
        assert rc == 1 and "comet-lite0" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------
# results that survive kills and mistakes
# --------------------------------------------------------------------------------------------------
def _track(src, out, model, *extra):
    return main(["track", str(src), "--model", str(model), "--output", str(out), "--no-progress", *extra])


def test_sigkill_keeps_every_written_row_and_a_playable_video(tmp_path, heads):
    """A real SIGKILL of a real ``comet-tracker track`` process, mid-run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from comet_tracker.data.video import writing_marker

    write_sequence(tmp_path / "seq", n=400)
    out = tmp_path / "out"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "comet_tracker.cli", "track", str(tmp_path / "seq"), "--model", str(heads["classifier"]),
         "--output", str(out), "--video", "--no-progress"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    boxes = out / "boxes.txt"
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if boxes.is_file() and boxes.read_text().count("\n") >= 12:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = boxes.read_text().splitlines()
    assert 12 <= len(lines) < 400
    for line in lines:  # every row complete and parseable
        cells = line.split(",")
        assert len(cells) == 6 and cells[5] in ("tracked", "uncertain", "lost")
        [float(c) for c in cells[:5]]
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "running" and run["model"] == str(heads["classifier"])
    # the orphaned encoder finishes the mp4 on its own
    video = out / "seq.mp4"
    deadline = time.monotonic() + 60
    while writing_marker(video).exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not writing_marker(video).exists()
    cap = cv2.VideoCapture(str(video))
    assert cap.isOpened()
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n >= len(lines) - 1  # every frame whose row was written (the frame follows its row)


def test_results_are_never_touched_before_the_new_run_is_valid(tmp_path, heads, capsys):
    gt = write_sequence(tmp_path / "seq", n=6)
    out = tmp_path / "out"
    assert _track(tmp_path / "seq", out, heads["full"]) == 0
    before = (out / "boxes.txt").read_text()
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "complete" and run["frames"] == 6 and run["model"] == str(heads["full"])
    assert run["tracker_config"]["algorithm"]["use_iou_net"] is True and "comet_tracker" in run
    capsys.readouterr()
    # a re-run into the same folder is refused, with or without a valid --init, and touches nothing
    for extra in (["--init", "1,2,0,4"], ["--init", "999,999,5,5", "--force"], [], ["--model", "atom"]):
        model = heads["classifier"] if "--model" not in extra else "atom"
        args = [a for a in extra if a != "--model" and a != "atom"]
        assert _track(tmp_path / "seq", out, model, *args) == 1
        assert (out / "boxes.txt").read_text() == before
    err = capsys.readouterr().err
    assert "--force" in err and "already holds results" in err and "lies entirely outside" in err
    # --force replaces them, and run.json says which model wrote them
    assert _track(tmp_path / "seq", out, heads["classifier"], "--force") == 0
    run = json.loads((out / "run.json").read_text())
    assert run["model"] == str(heads["classifier"]) and run["tracker_config"]["algorithm"]["use_iou_net"] is False
    np.testing.assert_allclose(read_rows(out / "boxes.txt")[0][0], gt[0])


def test_unwritable_output_fails_in_one_line_before_the_model_loads(tmp_path, capsys):
    write_sequence(tmp_path / "seq", n=2)
    a_file = tmp_path / "f"
    a_file.write_text("x")
    # an unknown model would fail too: the output error comes first, so nothing slow ran before it
    for output, msg in ((a_file, "exists and is not a folder"), (a_file / "o", "is a file, not a folder")):
        assert _track(tmp_path / "seq", output, "no-such-model") == 1
        err = capsys.readouterr().err
        assert msg in err and "no-such-model" not in err and "Traceback" not in err and err.count("\n") == 1


def test_degenerate_init_boxes_are_clear_errors_or_clamped(tmp_path, heads, capsys):
    write_sequence(tmp_path / "seq", n=3)
    out = tmp_path / "o"
    assert _track(tmp_path / "seq", out, heads["full"], "--init", "60,80,1e-300,1e-300") == 1
    err = capsys.readouterr().err
    assert "--init" in err and "at least 1 px" in err and "1e-300" in err and not out.exists()
    assert _track(tmp_path / "seq", out, heads["full"], "--init", "0,0,1e30,1e30") == 0
    boxes, _, _ = read_rows(out / "boxes.txt")
    assert np.all(boxes[:, 0] >= 0) and np.all(boxes[:, 0] + boxes[:, 2] <= 320.001)
    assert np.all(boxes[:, 1] >= 0) and np.all(boxes[:, 1] + boxes[:, 3] <= 240.001)
    np.testing.assert_allclose(boxes[0], [0, 0, 320, 240])  # row 0 clamped like every other row


def test_the_tracker_refuses_a_sub_pixel_box_naming_it():
    from comet_tracker.models.comet_net import build_network
    from comet_tracker.models.backbones import build_backbone
    from comet_tracker.track.tracker import Tracker, TrackerConfig

    tracker = Tracker(build_backbone("efficientnet_lite0", weights=None), None,
                      TrackerConfig(use_iou_net=False, backbone_runtime="torch"))
    image = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ValueError, match=r"box_xywh: width and height must be at least 1 px, got \[10.0, 10.0, 1e-300"):
        tracker.initialize(image, [10, 10, 1e-300, 5])
    del build_network


def test_short_ground_truth_still_tracks_every_frame(tmp_path, heads):
    write_sequence(tmp_path / "seq", n=15)
    gt = tmp_path / "seq" / "groundtruth.txt"
    gt.write_text("\n".join(gt.read_text().splitlines()[:5]) + "\n")
    out = tmp_path / "o"
    assert _track(tmp_path / "seq", out, heads["classifier"]) == 0
    assert len((out / "boxes.txt").read_text().splitlines()) == 15


def test_unusable_first_ground_truth_row_says_so_and_offers_init(tmp_path, heads, capsys):
    gt = write_sequence(tmp_path / "seq", n=4)
    path = tmp_path / "seq" / "groundtruth.txt"
    rows = path.read_text().splitlines()
    path.write_text("\n".join(["nan,nan,nan,nan"] + rows[1:]) + "\n")
    assert _track(tmp_path / "seq", tmp_path / "o", heads["full"]) == 1
    err = capsys.readouterr().err
    assert "row 1" in err and "nan" in err and "--init" in err and "use a sequence folder" not in err
    path.write_text("not a box\n")
    assert _track(tmp_path / "seq", tmp_path / "o", heads["full"]) == 1
    assert "--init" in capsys.readouterr().err
    init = ",".join(str(v) for v in gt[0])
    assert _track(tmp_path / "seq", tmp_path / "o", heads["full"], "--init", init) == 0


def test_a_truncated_video_says_it_ended_early(tmp_path, heads, capsys):
    rng = np.random.default_rng(0)
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (160, 120))
    for i in range(40):
        f = (rng.random((120, 160, 3)) * 255).astype(np.uint8)
        f[40:60, 20 + 2 * i:40 + 2 * i] = 255
        w.write(f)
    w.release()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # the header still announces 40 frames
    out = tmp_path / "o"
    assert _track(path, out, heads["classifier"], "--init", "20,40,20,20") == 0
    rows = len((out / "boxes.txt").read_text().splitlines())
    assert 1 <= rows < 40
    err = capsys.readouterr().err
    assert f"read {rows} of the 40 frames" in err and "ended early" in err
    run = json.loads((out / "run.json").read_text())
    assert run["frames"] == rows and run["status"] == "complete" and "40" in run["ended_early"]
