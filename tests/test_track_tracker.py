"""The Tracker behind the public contract: plumbing, robustness, loading, determinism."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from comet_tracker.config import replace
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.tracker import STATE_OF_FLAG, Tracker, TrackOutput, load_tracker

STATES = {"tracked", "uncertain", "lost"}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def frames_with_target(n: int = 8, size=(240, 320), box=(120.0, 100.0, 24.0, 20.0), step=(3.0, 1.0), seed: int = 0):
    rng = np.random.default_rng(seed)
    H, W = size
    noise = rng.random((max(2, H // 8), max(2, W // 8), 3)).astype(np.float32)
    bg = (cv2.resize(noise, (W, H), interpolation=cv2.INTER_CUBIC) * 100 + 60).clip(0, 255).astype(np.uint8)
    tex = (rng.random((int(box[3]), int(box[2]), 3)) * 255).astype(np.uint8)
    frames, boxes = [], []
    for t in range(n):
        x, y = box[0] + step[0] * t, box[1] + step[1] * t
        img = bg.copy()
        xi, yi = int(round(x)), int(round(y))
        x0, y0 = max(xi, 0), max(yi, 0)
        x1, y1 = min(xi + tex.shape[1], W), min(yi + tex.shape[0], H)
        if x1 > x0 and y1 > y0:
            img[y0:y1, x0:x1] = tex[y0 - yi : y1 - yi, x0 - xi : x1 - xi]
        frames.append(img)
        boxes.append((xi, yi, box[2], box[3]))
    return frames, np.asarray(boxes, dtype=np.float64)


def quick(**overrides) -> TrackerConfig:
    """Defaults with a lighter first frame (fewer augmentations) for robustness tests."""
    cfg = TrackerConfig(backbone_runtime="torch", **overrides)
    return replace(cfg, **{"augmentation.rotate": [10.0], "augmentation.blur": [[2.0, 2.0]], "augmentation.dropout_count": 2})


def check_output(out: TrackOutput, image_wh: tuple[int, int]) -> None:
    assert isinstance(out, TrackOutput)
    box = out.box
    assert box.shape == (4,) and box.dtype == np.float64
    assert np.all(np.isfinite(box)), box
    W, H = image_wh
    assert box[2] >= 1.0 - 1e-9 and box[3] >= 1.0 - 1e-9, box
    assert box[0] >= 0 and box[1] >= 0 and box[0] + box[2] <= W + 1e-9 and box[1] + box[3] <= H + 1e-9, box
    assert math.isfinite(out.score)
    assert out.state in STATES


@pytest.fixture(scope="module")
def random_head():
    from comet_tracker.models.comet_net import build_network

    torch.manual_seed(0)
    return build_network("comet", "efficientnet_lite0")


def test_state_mapping_follows_the_classifier_flags():
    assert STATE_OF_FLAG == {"normal": "tracked", "hard_negative": "tracked", "uncertain": "uncertain", "not_found": "lost"}


def test_full_pipeline_with_a_random_head_is_finite_and_timed(lite0, random_head):
    frames, boxes = frames_with_target(6)
    tr = Tracker(lite0, random_head, quick())
    tr.initialize(frames[0], boxes[0])
    for f in frames[1:]:
        check_output(tr.track(f), (320, 240))
    s = tr.timings.summary()
    assert s["frames"] == 5 and s["fps"] > 0
    assert set(s["ms"]) == {"crop", "backbone", "classifier", "refinement", "other"}
    assert s["ms"]["backbone"] > 0 and s["init_ms"] > 0
    assert abs(sum(s["share"].values()) - 1.0) < 1e-6
    assert s["cpu_ms_per_frame"] > 0 and set(s["cpu_ms"]) == set(s["ms"])
    tr.timings.reset()
    assert tr.timings.frames == 0


def test_grayscale_and_rgba_frames_are_accepted(lite0):
    frames, boxes = frames_with_target(4)
    tr = Tracker(lite0, None, quick(use_iou_net=False))
    tr.initialize(cv2.cvtColor(frames[0], cv2.COLOR_RGB2GRAY), boxes[0])
    check_output(tr.track(cv2.cvtColor(frames[1], cv2.COLOR_RGB2GRAY)[:, :, None]), (320, 240))
    check_output(tr.track(cv2.cvtColor(frames[2], cv2.COLOR_RGB2RGBA)), (320, 240))
    check_output(tr.track(frames[3]), (320, 240))


def test_bad_images_and_boxes_are_clear_errors(lite0):
    frames, boxes = frames_with_target(2)
    tr = Tracker(lite0, None, quick(use_iou_net=False))
    with pytest.raises(RuntimeError, match="initialize"):
        tr.track(frames[0])
    for bad in ([np.nan, 10, 20, 20], [10, 10, 0, 20], [10, 10, 20, -3], [1, 2, 3], "abc"):
        with pytest.raises(ValueError, match="box_xywh"):
            tr.initialize(frames[0], bad)
    with pytest.raises(ValueError, match="outside"):
        tr.initialize(frames[0], [400, 10, 20, 20])
    with pytest.raises(ValueError, match="image"):
        tr.initialize(frames[0].astype(np.float32), boxes[0])
    with pytest.raises(ValueError, match="image"):
        tr.initialize([[1, 2], [3, 4]], boxes[0])  # type: ignore[arg-type]
    tr.initialize(frames[0], boxes[0])
    with pytest.raises(ValueError, match="frame size 160x120 differs from the first frame's 320x240"):
        tr.track(cv2.resize(frames[1], (160, 120)))
    check_output(tr.track(frames[1]), (320, 240))  # still usable after the error


def test_all_black_frames_border_targets_and_partial_init_boxes(lite0):
    tr = Tracker(lite0, None, quick(use_iou_net=False))
    frames, boxes = frames_with_target(3)
    black = np.zeros_like(frames[0])
    tr.initialize(frames[0], boxes[0])
    outs = [tr.track(black) for _ in range(3)]
    for o in outs:
        check_output(o, (320, 240))
    assert outs[-1].state == "lost"
    tr.initialize(black, (100, 100, 20, 20))  # nothing to see at all
    for _ in range(2):
        check_output(tr.track(black), (320, 240))
    # targets at and beyond the border, moving out of the frame
    frames, boxes = frames_with_target(6, box=(300.0, 220.0, 24.0, 20.0), step=(5.0, 4.0))
    tr.initialize(frames[0], boxes[0])
    for f in frames[1:]:
        check_output(tr.track(f), (320, 240))
    frames, boxes = frames_with_target(3, box=(0.0, 0.0, 24.0, 20.0), step=(0.0, 0.0))
    tr.initialize(frames[0], (-12.0, -8.0, 30.0, 25.0))  # partly outside the image
    for f in frames[1:]:
        check_output(tr.track(f), (320, 240))


def test_random_head_robustness_on_hard_inputs(lite0, random_head):
    tr = Tracker(lite0, random_head, quick())
    frames, boxes = frames_with_target(4, box=(310.0, 5.0, 30.0, 12.0), step=(4.0, -3.0))
    tr.initialize(frames[0], (305.0, -4.0, 30.0, 12.0))
    for f in frames[1:]:
        check_output(tr.track(f), (320, 240))
    check_output(tr.track(np.zeros_like(frames[0])), (320, 240))


@pytest.mark.slow
def test_4k_frame_with_a_2x2_target_and_a_huge_target(lite0, random_head):
    H, W = 2160, 3840
    img = np.full((H, W, 3), 90, np.uint8)
    img[1000:1002, 2000:2002] = 255
    tr = Tracker(lite0, random_head, quick())
    tr.initialize(img, (2000, 1000, 2, 2))
    assert tr.crop_size == 288 and tr.target_scale == pytest.approx(10 / 288)
    for _ in range(2):
        check_output(tr.track(img), (W, H))
    img[200:1900, 300:3500] = 200
    tr.initialize(img, (300, 200, 3200, 1700))  # search region far larger than the frame
    for _ in range(2):
        check_output(tr.track(img), (W, H))


def test_tiny_image_and_tiny_target(lite0, random_head):
    img = np.zeros((6, 8, 3), np.uint8)
    img[2:4, 3:5] = 255
    tr = Tracker(lite0, random_head, quick())
    tr.initialize(img, (3, 2, 2, 2))
    for _ in range(2):
        check_output(tr.track(img), (8, 6))


def test_same_seed_gives_identical_results(lite0, random_head):
    frames, boxes = frames_with_target(5)

    def run(seed):
        tr = Tracker(lite0, random_head, quick(seed=seed))
        tr.initialize(frames[0], boxes[0])
        return np.stack([tr.track(f).box for f in frames[1:]])

    np.testing.assert_array_equal(run(3), run(3))


@pytest.mark.slow
def test_variants_of_the_flow_run(lite0, random_head):
    frames, boxes = frames_with_target(4)
    for cfg in (
        quick(iounet_augmentation=True),
        quick(use_classifier=False),
        quick(update_projection_matrix=False, init_CG_iter=12, window_output=True, feature_window=True),
        quick(score_interpolation="bicubic", topk_weighting="iou", rescore_after_last_step=True, cle_objective="l1"),
        quick(augmentation_expansion_factor=1.5, use_iounet_pos_for_learning=False),
        quick(use_augmentation=False, train_skipping=1),
        quick(min_image_sample_size=64.0**2),  # crop size follows the target: 5 * sqrt(24 * 20) -> 96
        quick(feature_size_odd=True),  # 304 crop, 19 x 19 classifier map
    ):
        tr = Tracker(lite0, random_head, cfg)
        tr.initialize(frames[0], boxes[0])
        if cfg.min_image_sample_size < cfg.max_image_sample_size:
            assert tr.crop_size == 96 and tr.target_scale == 1.0
        for f in frames[1:]:
            check_output(tr.track(f), (320, 240))
        if cfg.feature_size_odd:
            assert tr.crop_size == 304 and tr.classifier.H == 19


def test_atom_variant_head_without_cle(lite0):
    from comet_tracker.models.comet_net import build_network

    torch.manual_seed(1)
    atom = build_network("atom", "efficientnet_lite0")
    frames, boxes = frames_with_target(3)
    tr = Tracker(lite0, atom, quick())
    tr.initialize(frames[0], boxes[0])
    for f in frames[1:]:
        check_output(tr.track(f), (320, 240))


def test_thread_setting_is_restored(lite0):
    frames, boxes = frames_with_target(2)
    tr = Tracker(lite0, None, quick(use_iou_net=False, small_op_threads=1))
    torch.set_num_threads(2)
    try:
        tr.initialize(frames[0], boxes[0])
        tr.track(frames[1])
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)


def test_constructor_checks(lite0, random_head):
    with pytest.raises(ValueError, match="head"):
        Tracker(lite0, None, quick())
    with pytest.raises(ValueError, match="backbone"):
        Tracker(object(), random_head, quick())
    with pytest.raises(ValueError, match="config"):
        Tracker(lite0, random_head, {"use_iou_net": False})  # type: ignore[arg-type]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_same_code_on_cuda(lite0, random_head):  # pragma: no cover - needs a GPU
    frames, boxes = frames_with_target(4)
    tr = Tracker(lite0, random_head, quick(), device="cuda")
    tr.initialize(frames[0], boxes[0])
    for f in frames[1:]:
        check_output(tr.track(f), (320, 240))


# --------------------------------------------------------------------------------------------------
# load_tracker
# --------------------------------------------------------------------------------------------------
def test_load_tracker_from_a_checkpoint_applies_card_and_overrides(tmp_path, random_head):
    from comet_tracker.models.checkpoint import save_head

    path = tmp_path / "head.safetensors"
    save_head(random_head, path, card={"tracker": {"iounet_k": 5, "box_refinement_iter": 2}})
    tr = load_tracker(path, backbone_runtime="torch", box_refinement_iter=4)
    assert tr.config.iounet_k == 5 and tr.config.box_refinement_iter == 4
    assert tr.head is not None and tr.name == "head"
    frames, boxes = frames_with_target(2)
    tr.initialize(frames[0], boxes[0])
    check_output(tr.track(frames[1]), (320, 240))
    bad = tmp_path / "bad.safetensors"
    save_head(random_head, bad, card={"tracker": {"no_such_key": 1}})
    with pytest.raises(ValueError, match="no_such_key"):
        load_tracker(bad)


def test_device_errors_are_clear():
    with pytest.raises(ValueError, match="device"):
        load_tracker("comet-lite0", device="toaster", use_iou_net=False)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            load_tracker("comet-lite0", device="cuda", use_iou_net=False)


def test_load_tracker_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match="unknown config key 'dispalcement_scale'"):
        load_tracker("comet-lite0", dispalcement_scale=0.8)
    with pytest.raises(ValueError, match="unknown name 'nope'"):
        load_tracker("nope")
    with pytest.raises(FileNotFoundError, match="not found"):
        load_tracker(str(tmp_path / "missing.safetensors"))
    with pytest.raises(FileNotFoundError, match="COMET_R50_BACKBONE"):
        load_tracker("comet-r50")


def test_comet_lite0_without_shipped_weights_fails_clearly():
    from comet_tracker.models.zoo import bundled_weight_path

    if bundled_weight_path("comet-lite0.safetensors").is_file():
        pytest.skip("the trained comet-lite0 head is installed")
    with pytest.raises(FileNotFoundError, match="comet-lite0.*not installed"):
        load_tracker("comet-lite0")
    # the classifier-only tracker needs no head file
    tr = load_tracker("comet-lite0", use_iou_net=False, backbone_runtime="torch")
    assert tr.head is None


def test_real_comet_lite0_tracks_a_synthetic_target():
    from comet_tracker.models.zoo import bundled_weight_path

    if not bundled_weight_path("comet-lite0.safetensors").is_file():
        pytest.skip("the trained comet-lite0 head (src/comet_tracker/weights/comet-lite0.safetensors) is not installed yet")
    frames, boxes = frames_with_target(20)
    tr = load_tracker("comet-lite0")
    tr.initialize(frames[0], boxes[0])
    errs = []
    for f, b in zip(frames[1:], boxes[1:]):
        out = tr.track(f)
        check_output(out, (320, 240))
        errs.append(np.hypot(*((out.box[:2] + out.box[2:] / 2) - (b[:2] + b[2:] / 2))))
    assert np.mean(np.asarray(errs) < 10.0) >= 0.9


def test_got10k_adapter(lite0):
    pytest.importorskip("got10k")
    from PIL import Image

    from comet_tracker.track.got10k_adapter import Got10kTracker

    frames, boxes = frames_with_target(3)
    adapter = Got10kTracker(Tracker(lite0, None, quick(use_iou_net=False)), name="comet-test")
    assert adapter.name == "comet-test" and adapter.is_deterministic
    adapter.init(Image.fromarray(frames[0]), boxes[0])
    box = adapter.update(Image.fromarray(frames[1]).convert("L"))
    assert box.shape == (4,) and np.all(np.isfinite(box))
