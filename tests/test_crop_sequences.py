"""Crop sequences (``crops.txt``): the folder reader's checks, the crop-to-frame mapping, source-frame
gaps in the pair sampler, and frame canvases (``canvas=True``), on tiny sequences built in tmp_path."""
from __future__ import annotations

import pickle
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from comet_tracker.data import Sequence, load_dataset, read_image
from comet_tracker.data.folder import crop_box_to_frame, read_crops_file
from comet_tracker.train.config import DataConfig
from comet_tracker.train.sampler import PairSampler, sample_rng

HEADER = "# source_frame_index,x0,y0,scale,frame_width,frame_height\n"
NAN = (float("nan"),) * 4


def _texture(h: int, w: int, seed: int) -> np.ndarray:
    """A smooth colour pattern (JPEG keeps it close, so pasted regions are recognisable)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = np.random.default_rng(seed).uniform(0.05, 0.3, size=3)
    img = np.stack([128 + 100 * np.sin(r[c] * x + (c + 1) * r[c] * y) for c in range(3)], axis=2)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_crop_seq(
    root: Path,
    name: str,
    crops: list[tuple],
    gt: list[tuple],
    sizes: list[tuple[int, int]] | None = None,
    *,
    n_images: int | None = None,
) -> Path:
    """A crop sequence: ``img/`` JPEGs (sizes ``(w, h)``), ``groundtruth.txt`` and ``crops.txt``."""
    seq = root / name
    (seq / "img").mkdir(parents=True, exist_ok=True)
    n = len(gt) if n_images is None else n_images
    sizes = sizes or [(24, 20)] * n
    for i in range(n):
        w, h = sizes[i % len(sizes)]
        assert cv2.imwrite(str(seq / "img" / f"{i + 1:06d}.jpg"), _texture(h, w, i))
    (seq / "groundtruth.txt").write_text("".join(",".join(str(v) for v in b) + "\n" for b in gt))
    (seq / "crops.txt").write_text(HEADER + "".join(",".join(str(v) for v in c) + "\n" for c in crops))
    return seq


def make_plain_seq(root: Path, name: str, n: int = 3) -> Path:
    seq = root / name
    (seq / "img").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        assert cv2.imwrite(str(seq / "img" / f"{i + 1:06d}.jpg"), _texture(20, 24, i))
    (seq / "groundtruth.txt").write_text("".join("2,3,4,5\n" for _ in range(n)))
    return seq


# ------------------------------------------------------------------------------------ reader checks


def test_crop_rows_must_match_groundtruth_and_images(tmp_path):
    crops = [(1, 0, 0, 1.0, 64, 48), (4, 0, 0, 1.0, 64, 48)]
    seq = make_crop_seq(tmp_path / "a", "s", crops, [(1, 2, 3, 4)] * 3)
    with pytest.raises(ValueError, match=re.escape(str(seq / "crops.txt")) + r": 2 crop rows.*3 rows"):
        load_dataset("folder", tmp_path / "a")
    # GT and crops agree, but there is one image more: refused too (not truncated with a warning).
    seq = make_crop_seq(tmp_path / "b", "s", crops, [(1, 2, 3, 4)] * 2, n_images=3)
    with pytest.raises(ValueError, match=re.escape(str(seq / "crops.txt")) + r".* 3 images"):
        load_dataset("folder", tmp_path / "b")


@pytest.mark.parametrize(
    "rows, line, what",
    [
        (["1,0,0,1.0,64"], 2, "expected 6 values, got 5"),
        (["1,0,0,1.0,64,48", "2,0,zero,1.0,64,48"], 3, "source_frame_index,x0,y0,scale"),
        (["1.5,0,0,1.0,64,48"], 2, "source_frame_index"),
        (["1,0,0,0,64,48"], 2, "finite and positive"),
        (["1,0,0,1.0,nan,48"], 2, "finite and positive"),
        (["1,0,0,1.0,64,-48"], 2, "finite and positive"),
        (["5,0,0,1.0,64,48", "", "5,0,0,1.0,64,48"], 4, r"must increase \(5 then 5\)"),
    ],
)
def test_malformed_crops_lines_name_file_and_line(tmp_path, rows, line, what):
    path = tmp_path / "crops.txt"
    path.write_text(HEADER + "\n".join(rows) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{path}:{line}:") + ".*" + what):
        read_crops_file(path)


def test_malformed_crops_line_through_the_reader(tmp_path):
    seq = make_crop_seq(tmp_path, "s", [(1, 0, 0, 1.0, 64, 48)], [(1, 2, 3, 4)] * 2)
    (seq / "crops.txt").write_text(HEADER + "1,0,0,1.0,64,48\n2,0,0,1.0,64\n")
    with pytest.raises(ValueError, match=re.escape(f"{seq / 'crops.txt'}:3:")):
        load_dataset("folder", tmp_path)
    (seq / "crops.txt").write_text(HEADER)
    with pytest.raises(ValueError, match=re.escape(f"{seq / 'crops.txt'}: no crop rows")):
        load_dataset("folder", tmp_path)


def test_frame_numbers_and_crops_are_read(tmp_path):
    crops = [(1, 10, 20, 1.0, 320, 240), (11, 12, 22, 0.5, 320, 240), (21, 12, 22, 0.5, 320, 240)]
    seq_dir = make_crop_seq(tmp_path, "s", crops, [(1, 2, 3, 4), (2, 3, 4, 5), NAN])
    # blank lines and further comment lines are skipped; tabs/spaces separate as in groundtruth.txt
    (seq_dir / "crops.txt").write_text(HEADER + "1,10,20,1.0,320,240\n\n# note\n11 12 22 0.5 320 240\n21\t12\t22\t0.5\t320\t240\n")
    (s,) = load_dataset("folder", tmp_path)
    assert s.extra["frame_numbers"].dtype == np.int64
    np.testing.assert_array_equal(s.extra["frame_numbers"], [1, 11, 21])
    np.testing.assert_array_equal(s.extra["crops"], np.array([c[1:] for c in crops], dtype=np.float64))
    assert s.extra["crops_file"] == seq_dir / "crops.txt"
    assert "canvas" not in s.extra and len(s.frames) == 3  # default: the crops themselves, GT in crop pixels
    np.testing.assert_array_equal(s.boxes[:2], [[1, 2, 3, 4], [2, 3, 4, 5]])
    assert s.visible.tolist() == [True, True, False]
    assert s.frame(1).shape == (20, 24, 3)
    # a plain sequence has none of the crop entries
    make_plain_seq(tmp_path / "plain", "p")
    (p,) = load_dataset("folder", tmp_path / "plain")
    assert not {"frame_numbers", "crops", "crops_file"} & set(p.extra)


def test_crop_box_to_frame_inverts_the_crop_rule():
    rng = np.random.default_rng(0)
    n = 200
    frame = np.column_stack([rng.uniform(0, 1200, n), rng.uniform(0, 650, n), rng.uniform(2, 300, (n, 2))])
    x0 = np.floor(rng.uniform(0, 1, n) * frame[:, 0])
    y0 = np.floor(rng.uniform(0, 1, n) * frame[:, 1])
    scale = np.where(rng.uniform(size=n) < 0.5, 1.0, rng.uniform(0.2, 1.0, n))
    crops = np.column_stack([x0, y0, scale, np.full(n, 1280.0), np.full(n, 720.0)])
    # the train_crops README's rule: crop GT = ((x - x0) * s, (y - y0) * s, w * s, h * s)
    crop_gt = np.column_stack([(frame[:, 0] - x0) * scale, (frame[:, 1] - y0) * scale, frame[:, 2:] * scale[:, None]])
    np.testing.assert_allclose(crop_box_to_frame(crop_gt, crops), frame, rtol=1e-12, atol=1e-9)
    # worked example, and absent rows stay absent
    out = crop_box_to_frame(np.array([[10.0, 20, 30, 40], NAN]), np.array([[100.0, 50, 0.5, 1280, 720]] * 2))
    np.testing.assert_allclose(out[0], [120, 90, 60, 80])
    assert np.isnan(out[1]).all()


# ------------------------------------------------------------------------------------ pair sampler


def _crop_sequence(n: int, frame_numbers, absent=()) -> Sequence:
    boxes = np.tile([10.0, 10.0, 5.0, 5.0], (n, 1))
    boxes[list(absent)] = np.nan
    return Sequence("crops", [], boxes, loader=lambda i: np.zeros((8, 8, 3), np.uint8), num_frames=n,
                    dataset="folder", extra={"frame_numbers": np.asarray(frame_numbers, dtype=np.int64)})


def _draws(sampler: PairSampler, count: int, seed: int = 0) -> list[tuple[int, int]]:
    return [(p.reference, p.test) for p in (sampler.draw(sample_rng(seed, 0, 0, i)) for i in range(count))]


def test_absent_frames_of_a_crop_sequence_are_never_drawn(tmp_path):
    n = 30
    absent = {3, 4, 5, 17, 29}
    gt = [NAN if i in absent else (5.0 + i, 6.0, 7.0, 8.0) for i in range(n)]
    crops = [(1 + 10 * i, 0, 0, 1.0, 64, 48) for i in range(n)]
    make_crop_seq(tmp_path, "s", crops, gt)
    (seq,) = load_dataset("folder", tmp_path)
    assert set(np.flatnonzero(~seq.visible)) == absent
    sampler = PairSampler([[seq]], ["folder"], [1.0], DataConfig(max_gap=25))
    pairs = _draws(sampler, 3000)
    refs, tests = {r for r, _ in pairs}, {t for _, t in pairs}
    assert not (refs | tests) & absent
    assert refs == tests == set(range(n)) - absent  # every visible frame is used, as reference and as test


@pytest.mark.parametrize("gap, offsets", [(15, {-1, 0, 1}), (10, {-1, 0}), (11, {-1, 0, 1}), (21, {-2, -1, 0, 1, 2}),
                                          (9, {0})])
def test_max_gap_is_measured_in_source_frames(gap, offsets):
    # images 10 source frames apart: ATOM's half-open window [ref - gap, ref + gap) in source frames
    # holds ref - 10 from gap 10 on, but ref + 10 only from gap 11 on.
    n = 40
    seq = _crop_sequence(n, 1 + 10 * np.arange(n))
    sampler = PairSampler([[seq]], ["folder"], [1.0], DataConfig(max_gap=gap))
    pairs = _draws(sampler, 3000)
    assert {t - r for r, t in pairs} == offsets
    # near the ends the window is clipped, not shifted
    assert {t for r, t in pairs if r == 0} == {o for o in offsets if o >= 0}


def test_max_gap_in_source_frames_with_uneven_steps_and_absent_frames():
    # 22 images (the sampler's minimum sequence length is 20), unevenly spaced source frames
    numbers = np.concatenate([[1, 2, 3, 10, 30, 31, 32, 60, 61, 100], 200 + 3 * np.arange(12)])
    absent = {2, 8}
    seq = _crop_sequence(len(numbers), numbers, absent)
    gap = 8
    sampler = PairSampler([[seq]], ["folder"], [1.0], DataConfig(max_gap=gap))
    vis = np.flatnonzero(seq.visible)
    allowed = {(int(r), int(t)) for r in vis for t in vis if -gap <= numbers[t] - numbers[r] < gap}
    drawn = set(_draws(sampler, 6000))
    assert drawn == allowed  # exactly the pairs within [ref - gap, ref + gap) source frames, all of them


def _old_draw(sampler: PairSampler, rng: np.random.Generator) -> tuple[int, str, int, int]:
    """The draw before crop sequences (image indices of visible frames), written out independently."""
    d = int(rng.choice(len(sampler.sequences), p=sampler.probabilities)) if len(sampler.sequences) > 1 else 0
    k = int(rng.integers(len(sampler.sequences[d])))
    seq = sampler.sequences[d][k]
    vis = np.flatnonzero(seq.visible)
    if sampler.is_image[d]:
        frame = int(vis[rng.integers(len(vis))])
        return d, seq.name, frame, frame
    ref = int(vis[rng.integers(len(vis))])
    gap = sampler.config.max_gap
    lo = int(np.searchsorted(vis, ref - gap, side="left"))
    hi = int(np.searchsorted(vis, ref + gap, side="left"))
    test = int(vis[lo + rng.integers(hi - lo)])
    return d, seq.name, ref, test


def test_non_crop_sequences_draw_the_same_pairs_as_before():
    def seq(n, name, absent=(), dataset="toy"):
        boxes = np.tile([10.0, 10.0, 5.0, 5.0], (n, 1))
        boxes[list(absent)] = np.nan
        return Sequence(name, [], boxes, loader=lambda i: np.zeros((8, 8, 3), np.uint8), num_frames=n, dataset=dataset)

    videos = [seq(60, "a", range(20, 31)), seq(25, "b"), seq(300, "c", [0, 5, 6, 7, 150, 299])]
    images = [seq(1, f"img{i}", dataset="det") for i in range(4)]
    for max_gap in (7, 50):
        sampler = PairSampler([videos, images], ["toy", "det"], [3.0, 1.0], DataConfig(max_gap=max_gap))
        new = [(p.dataset, p.sequence.name, p.reference, p.test) for p in (sampler.draw(sample_rng(5, 0, 1, i)) for i in range(2000))]
        old = [_old_draw(sampler, sample_rng(5, 0, 1, i)) for i in range(2000)]
        assert new == old
    # a crop sequence whose images are consecutive source frames draws what the plain sequence draws
    plain = seq(60, "a", range(20, 31))
    crop = Sequence("a", [], plain.boxes, loader=plain.loader, num_frames=60, extra={"frame_numbers": 101 + np.arange(60)})
    a = PairSampler([[plain]], ["toy"], [1.0], DataConfig(max_gap=9))
    b = PairSampler([[crop]], ["toy"], [1.0], DataConfig(max_gap=9))
    assert _draws(a, 1000, seed=2) == _draws(b, 1000, seed=2)


# ------------------------------------------------------------------------------------ frame canvases


def _canvas_dataset(root: Path) -> Path:
    crops = [
        (7, 50, 20, 1.0, 160, 100),  # a 40 x 30 crop at scale 1
        (9, 10, 30, 0.5, 160, 100),  # a 20 x 16 crop of a 40 x 32 frame window, downscaled by 2
        (11, 0, 0, 1.0, 160, 100),  # target absent (NaN GT)
    ]
    gt = [(5.0, 6.0, 10.0, 8.0), (2.0, 3.0, 4.0, 5.0), NAN]
    return make_crop_seq(root, "s", crops, gt, sizes=[(40, 30), (20, 16), (24, 20)])


def test_canvas_frames_and_ground_truth(tmp_path):
    seq_dir = _canvas_dataset(tmp_path)
    (s,) = load_dataset("folder", tmp_path, canvas=True)
    assert len(s) == 3 and s.frames == [] and s.extra["canvas"] is True
    assert s.extra["crop_frames"] == [seq_dir / "img" / f"{i:06d}.jpg" for i in (1, 2, 3)]
    np.testing.assert_array_equal(s.extra["frame_numbers"], [7, 9, 11])
    crop0 = read_image(seq_dir / "img" / "000001.jpg")
    crop1 = read_image(seq_dir / "img" / "000002.jpg")

    f0 = s.frame(0)
    assert f0.shape == (100, 160, 3) and f0.dtype == np.uint8  # frame_height x frame_width of crops.txt
    np.testing.assert_array_equal(f0[20:50, 50:90], crop0)  # scale 1: pasted pixel-exact at (x0, y0)
    fill = np.round(crop0.reshape(-1, 3).mean(axis=0)).astype(np.uint8)  # the rest: the crop's mean colour
    outside = np.ones((100, 160), bool)
    outside[20:50, 50:90] = False
    assert (f0[outside] == fill).all()
    np.testing.assert_allclose(s.boxes[0], [55, 26, 10, 8])  # (x0 + x, y0 + y, w, h)

    f1 = s.frame(1)
    assert f1.shape == (100, 160, 3)
    np.testing.assert_array_equal(f1[30:62, 10:50], cv2.resize(crop1, (40, 32), interpolation=cv2.INTER_LINEAR))
    np.testing.assert_allclose(s.boxes[1], [14, 36, 8, 10])  # scale 0.5: offsets and sizes doubled

    assert np.isnan(s.boxes[2]).all() and s.visible.tolist() == [True, True, False]
    assert s.frame(2).shape == (100, 160, 3)
    # the default read of the same folder is untouched: crops, crop-pixel GT
    (raw,) = load_dataset("folder", tmp_path)
    np.testing.assert_array_equal(raw.boxes[:2], [[5, 6, 10, 8], [2, 3, 4, 5]])
    assert raw.frame(0).shape == (30, 40, 3)
    np.testing.assert_allclose(crop_box_to_frame(raw.boxes, raw.extra["crops"]), s.boxes)


def test_canvas_sequences_pickle_and_subset(tmp_path):
    _canvas_dataset(tmp_path)
    (s,) = load_dataset("folder", tmp_path, canvas="true")  # the string form (command-line options)
    again = pickle.loads(pickle.dumps(s))  # spawned evaluation workers receive sequences by pickle
    np.testing.assert_array_equal(again.frame(1), s.frame(1))
    np.testing.assert_array_equal(s.subset([1, 0]).frame(0), s.frame(1))


def test_canvas_option_errors(tmp_path):
    make_plain_seq(tmp_path / "plain", "p")
    with pytest.raises(ValueError, match=r"canvas=True: sequence 'p' has no .*crops.txt"):
        load_dataset("folder", tmp_path / "plain", canvas=True)
    with pytest.raises(ValueError, match=r"canvas=True: sequence 'p'"):  # the root is the sequence itself
        load_dataset("folder", tmp_path / "plain" / "p", canvas=True)
    assert len(load_dataset("folder", tmp_path / "plain", canvas=False)) == 1
    _canvas_dataset(tmp_path / "crops")
    with pytest.raises(ValueError, match="option 'canvas' expects true or false"):
        load_dataset("folder", tmp_path / "crops", canvas="sometimes")
    with pytest.raises(ValueError, match=r"unknown option 'canvass' \(did you mean 'canvas'\?\); valid options: canvas"):
        load_dataset("folder", tmp_path / "crops", canvass=True)
