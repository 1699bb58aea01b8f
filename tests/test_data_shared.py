"""The project's real data (``../shared/data``) through the readers, read in place (skipped when absent)."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from comet_tracker.data import load_dataset

pytestmark = pytest.mark.shared_data


def _strictly(fn):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the shared sets are clean: no count mismatch is expected
        return fn()


def test_train_crops_folder(shared_data):
    root = shared_data / "train_crops"
    seqs = _strictly(lambda: load_dataset("folder", root))
    assert len(seqs) == 20
    assert sum(len(s) for s in seqs) == 2046
    manifest = json.loads((root / "manifest.json").read_text())
    assert {s.name for s in seqs} == set(manifest)
    for s in seqs:
        m = manifest[s.name]
        assert len(s) == m["frames"], s.name
        assert s.frames[0].name == "000001.jpg" and s.visible[0], s.name  # every sequence starts on a GT box
        assert all(f.is_relative_to(root / s.name / "img") for f in s.frames)  # read in place, never copied
        # source frame numbers: the first column of crops.txt, read independently
        table = np.loadtxt(root / s.name / "crops.txt", delimiter=",", comments="#", ndmin=2)
        assert s.extra["crops_file"] == root / s.name / "crops.txt"
        np.testing.assert_array_equal(s.extra["frame_numbers"], table[:, 0].astype(np.int64))
        np.testing.assert_array_equal(s.extra["crops"], table[:, 1:])
        numbers = s.extra["frame_numbers"]
        assert numbers[0] == m["first"] and numbers[-1] <= m["last"], s.name
        assert set(np.diff(numbers).tolist()) == {m["step"]}, s.name  # image i and i+1 are k source frames apart
        assert (s.extra["crops"][:, 3:] == [m["width"], m["height"]]).all(), s.name
        assert int((~s.visible).sum()) == m["nan_frames"], s.name
        assert np.isnan(s.boxes[~s.visible]).all(), s.name  # absent: NaN rows, marked invisible
        vis = s.boxes[s.visible]
        assert np.isfinite(vis).all() and (vis[:, 2:] > 0).all(), s.name
    assert sum(int((~s.visible).sum()) for s in seqs) == 32
    car14 = next(s for s in seqs if s.name == "uav123_car14")  # leaves the view: source GT 274-298 is NaN
    numbers = car14.extra["frame_numbers"]
    np.testing.assert_array_equal(~car14.visible, (numbers >= 274) & (numbers <= 298))
    s0601 = next(s for s in seqs if s.name == "uavdt_S0601")  # hidden by a road sign in frames 29-37
    np.testing.assert_array_equal(~s0601.visible, (s0601.extra["frame_numbers"] >= 29) & (s0601.extra["frame_numbers"] <= 37))
    img = car14.frame(0)
    assert img.dtype == np.uint8 and img.ndim == 3
    x, y, w, h = car14.boxes[0]  # GT in crop pixels: inside the crop
    assert 0 <= x and 0 <= y and x + w <= img.shape[1] + 0.5 and y + h <= img.shape[0] + 0.5


def test_train_crops_canvas(shared_data):
    root = shared_data / "train_crops"
    raw, canvas = (
        _strictly(lambda: load_dataset("folder", root, sequences=["uav123_boat5", "uav123_car14"], canvas=c))
        for c in (False, True)
    )
    manifest = json.loads((root / "manifest.json").read_text())
    for r, c in zip(raw, canvas):
        m = manifest[c.name]
        assert len(c) == len(r) and not c.frames and c.extra["canvas"]
        np.testing.assert_array_equal(c.visible, r.visible)
        vis = c.boxes[c.visible]  # frame pixels, inside the frame
        assert (vis[:, :2] >= -0.5).all() and (vis[:, 0] + vis[:, 2] <= m["width"] + 0.5).all()
        assert (vis[:, 1] + vis[:, 3] <= m["height"] + 0.5).all()
        frame = c.frame(0)
        assert frame.shape == (m["height"], m["width"], 3)
    boat = canvas[0]
    assert (boat.extra["crops"][:, 2] < 1).all()  # every boat5 crop is downscaled: its canvas GT is larger
    assert (boat.boxes[:, 2] > raw[0].boxes[:, 2]).all()
    x0, y0 = canvas[1].extra["crops"][0, :2].astype(int)  # car14 crops are at scale 1: pasted pixel-exact
    crop = raw[1].frame(0)
    np.testing.assert_array_equal(canvas[1].frame(0)[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]], crop)


def test_real_validation_folder(shared_data):
    seqs = _strictly(lambda: load_dataset("folder", shared_data / "real"))
    assert sorted(s.name for s in seqs) == ["dtb70_Surfing06", "uav123_truck2", "uav123_wakeboard3", "uav123_wakeboard7"]
    assert {s.name: len(s) for s in seqs} == {"dtb70_Surfing06": 106, "uav123_truck2": 129,
                                            "uav123_wakeboard3": 275, "uav123_wakeboard7": 67}
    for s in seqs:
        assert s.visible.all()
        assert all(f.is_relative_to(shared_data / "real") for f in s.frames)
    surf = next(s for s in seqs if s.name == "dtb70_Surfing06")
    np.testing.assert_allclose(surf.boxes[1], [722.5, 308, 41, 60])  # decimals kept


def test_real_b_report_only_folder(shared_data):
    root = shared_data / "real_b"
    seqs = _strictly(lambda: load_dataset("folder", root))
    assert {s.name: len(s) for s in seqs} == {"dtb70_BMX3": 80, "uav123_person9": 122}
    manifest = json.loads((root / "manifest.json").read_text())
    for s in seqs:
        assert "frame_numbers" not in s.extra  # full frames, GT in frame pixels
        assert s.visible.all() and np.isfinite(s.boxes).all()
        assert all(f.is_relative_to(root / s.name / "img") for f in s.frames)
        assert s.frame(0).shape == (manifest[s.name]["height"], manifest[s.name]["width"], 3)
    bmx = next(s for s in seqs if s.name == "dtb70_BMX3")
    np.testing.assert_array_equal(bmx.boxes[0], [713, 610, 78, 109])


def test_train_det_boxes_json(shared_data):
    root = shared_data / "train_det"
    seqs = load_dataset("det", root)
    assert len(seqs) == 4087
    assert len({s.frames[0] for s in seqs}) == 205
    manifest = json.loads((root / "manifest.json").read_text())
    per_source = {src: sum(1 for s in seqs if s.extra["source"] == src) for src in manifest}
    assert per_source == {src: manifest[src]["boxes"] for src in manifest}
    for s in seqs[:: max(1, len(seqs) // 50)]:
        img_boxes = 1 + s.extra["distractors"][0].shape[0]
        same_image = sum(1 for q in seqs if q.frames[0] == s.frames[0])
        assert img_boxes == same_image
        assert s.frames[0].is_relative_to(root)
        assert (s.boxes[0, 2:] >= 2).all()
    labels = {}
    for s in seqs:
        labels[s.extra["label"]] = labels.get(s.extra["label"], 0) + 1
    assert labels["car"] == 3391 and labels["ship"] == 531
    one = load_dataset("det", root, sequences=["dota_devkit_examples"])
    assert len(one) == 595 and one[0].frame(0).ndim == 3
