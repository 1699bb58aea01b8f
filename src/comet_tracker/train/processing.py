"""The paper's training samples: crops, augmentation, proposals and targets (Sec. 3.1, 4.1).

For one pair (reference frame t, test frame t + zeta) this builds, in this order (docs/design.md §3.2):

1. one joint grayscale draw (p = 0.05) for both crops (ATOM);
2. the reference crop: a square of area ``5^2`` x target centred on the target (no jitter), resized
   to 288 x 288; the test crop: the same area around ATOM's jittered box (centre factor 4.5, scale
   factor 0.5: "some perturbation in the position and scale");
3. reference proposals: Algorithm 1 with (N/2 - 1, T2, max_ii) = (7, 0.8, 200) around the reference
   GT, giving the R = 8 reference boxes ``[G_t, P_t...]`` (R = 1 when the variant uses none);
4. test proposals: Algorithm 1 with (N, T1, max_ii) = (16, 0.1, 20) around the test GT, with targets
   ``2*IoU - 1`` and the normalised centre location error clamped to [-1, 1];
5. a horizontal flip of the reference crop and its boxes (p = 0.5, the paper's "flipping"), and a
   brightness factor U[0.8, 1.2] per crop (ATOM's jitter, the paper's "color jittering").

Every random number comes from the generator passed in, drawn in a fixed order whatever the
configuration, so a sample is a pure function of its key and, e.g., a flipped and an unflipped run of
the same key differ only by the flip. All geometry goes through ``comet_tracker.geometry``.
"""
from __future__ import annotations

import logging
import math
from typing import Any

import cv2
import numpy as np
import torch

from ..geometry import center_location_error, crop_transform, generate_proposals, sample_crop
from .config import ProcessingConfig
from .sampler import PairSampler, sample_rng

__all__ = ["PairProcessor", "PairDataset", "draw_proposals", "jitter_box", "flip_boxes_horizontal", "to_image_tensor", "SAMPLE_KEYS"]

log = logging.getLogger("comet_tracker.train")

# Keys of one processed sample (each a tensor; a DataLoader batch stacks them along dim 0).
SAMPLE_KEYS = ("ref_image", "test_image", "ref_boxes", "proposals", "iou_target", "cle_target", "test_box")


def jitter_box(box: np.ndarray, center_factor: float, scale_factor: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """ATOM's crop-placement jitter (docs/design.md §3.2): ``(centre', size')`` of the window's box.

    ``wh' = wh * exp(N(0,1) * scale_factor)`` per axis, ``c' = c + sqrt(w'h') * center_factor *
    (U(0,1) - 0.5)`` per axis. The four numbers are always drawn, so the stream is the same for any
    factors (zero factors give back the box itself).
    """
    gauss = rng.standard_normal(2)
    unif = rng.random(2)
    wh = box[2:4] * np.exp(gauss * scale_factor)
    center = box[0:2] + 0.5 * box[2:4] + math.sqrt(wh[0] * wh[1]) * center_factor * (unif - 0.5)
    return center, wh


def flip_boxes_horizontal(boxes: np.ndarray, width: float) -> np.ndarray:
    """Mirror xywh ``boxes`` in an image of ``width`` pixels: ``x' = width - x - w``."""
    out = np.array(boxes, dtype=np.float64, copy=True)
    out[..., 0] = width - boxes[..., 0] - boxes[..., 2]
    return out


def to_image_tensor(crop: np.ndarray, brightness: float = 1.0) -> torch.Tensor:
    """RGB uint8 HxWx3 -> float (3, H, W) in [0, 1], scaled by ``brightness`` and clamped (ATOM)."""
    t = torch.from_numpy(np.ascontiguousarray(crop)).permute(2, 0, 1).to(torch.float32)
    t.mul_(brightness / 255.0)
    if brightness > 1.0:
        t.clamp_(0.0, 1.0)
    return t.contiguous()


def _grayscale(crop: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)


def draw_proposals(
    c: ProcessingConfig, ref_gt: np.ndarray, test_gt: np.ndarray, num_reference_proposals: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Steps 3-4 of one sample: Algorithm 1 around both crops' boxes, and the test targets.

    Returns ``(ref_boxes, proposals, iou_target, cle_target)``: the R reference boxes ``[G_t, P_t...]``
    (T2, ``reference_max_iter``), the N test proposals (T1, ``test_max_iter``), their ``2*IoU - 1``
    and their clamped normalised centre errors. The reference proposals are drawn first. The
    feature pool (``feature_pool.py``) calls this to give a stored pair new proposals.
    """
    ref_props, _ = generate_proposals(
        ref_gt, num_reference_proposals, c.T2, c.reference_max_iter, rng,
        sigma_factors=c.sigma_factors, on_exhaust=c.on_exhaust, integer_rounding=c.integer_rounding,
    )  # fmt: skip
    ref_boxes = np.concatenate([ref_gt[None], ref_props], axis=0)
    proposals, ious = generate_proposals(
        test_gt, c.num_test_proposals, c.T1, c.test_max_iter, rng,
        sigma_factors=c.sigma_factors, on_exhaust=c.on_exhaust, integer_rounding=c.integer_rounding,
    )  # fmt: skip
    cle_target = center_location_error(test_gt[None], proposals, clamp=c.cle_clamp)
    return ref_boxes, proposals, 2.0 * ious - 1.0, np.asarray(cle_target, dtype=np.float64)


class PairProcessor:
    """Turns (reference image, box, test image, box) into one training sample of tensors.

    ``num_reference_proposals`` overrides ``config.num_reference_proposals`` (the trainer passes 0 for
    variants whose network takes only the reference GT). ``augment=False`` (validation) turns off
    grayscale, brightness and flip but keeps the crop jitter and proposals, which define the task.
    With ``force_flip`` (tests) the flip decision is still drawn but replaced.
    """

    def __init__(
        self,
        config: ProcessingConfig,
        num_reference_proposals: int | None = None,
        augment: bool = True,
        force_flip: bool | None = None,
    ) -> None:
        self.config = config
        self.num_reference_proposals = (
            config.num_reference_proposals if num_reference_proposals is None else int(num_reference_proposals)
        )
        if self.num_reference_proposals < 0:
            raise ValueError(f"num_reference_proposals: expected >= 0, got {num_reference_proposals!r}")
        self.augment = augment
        self.force_flip = force_flip

    @property
    def num_reference_boxes(self) -> int:
        """R: the reference GT plus its proposals."""
        return 1 + self.num_reference_proposals

    def _crop(self, image: np.ndarray, box: np.ndarray, center_f: float, scale_f: float, rng: np.random.Generator):
        c = self.config
        center, wh = jitter_box(box, center_f, scale_f, rng)
        tf = crop_transform(center, wh, c.search_area_factor, c.output_size)
        crop = sample_crop(image, tf, antialias=c.antialias)
        gt = np.asarray(tf.box_to_crop(box), dtype=np.float64)
        return crop, gt

    def __call__(
        self,
        ref_image: np.ndarray,
        ref_box: np.ndarray,
        test_image: np.ndarray,
        test_box: np.ndarray,
        rng: np.random.Generator,
    ) -> dict[str, Any]:
        c = self.config
        ref_box = np.asarray(ref_box, dtype=np.float64)
        test_box = np.asarray(test_box, dtype=np.float64)
        for name, b in (("reference box", ref_box), ("test box", test_box)):
            if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= 0 or b[3] <= 0:
                raise ValueError(f"{name}: expected a finite xywh box with w, h > 0, got {b.tolist()}")

        gray = rng.random() < c.grayscale_probability
        ref_crop, ref_gt = self._crop(
            ref_image, ref_box, c.reference_center_jitter_factor, c.reference_scale_jitter_factor, rng
        )
        test_crop, test_gt = self._crop(test_image, test_box, c.center_jitter_factor, c.scale_jitter_factor, rng)

        ref_boxes, proposals, iou_target, cle_target = draw_proposals(c, ref_gt, test_gt, self.num_reference_proposals, rng)

        flip = rng.random() < c.reference_flip_probability
        if self.force_flip is not None:
            flip = self.force_flip
        b = c.brightness_jitter
        f_ref, f_test = rng.uniform(1.0 - b, 1.0 + b, size=2)
        if not self.augment:
            gray, f_ref, f_test = False, 1.0, 1.0
            flip = bool(self.force_flip)
        if flip:
            ref_crop = cv2.flip(ref_crop, 1)
            ref_boxes = flip_boxes_horizontal(ref_boxes, c.output_size)
        if gray:
            ref_crop, test_crop = _grayscale(ref_crop), _grayscale(test_crop)

        return {
            "ref_image": to_image_tensor(ref_crop, float(f_ref)),
            "test_image": to_image_tensor(test_crop, float(f_test)),
            "ref_boxes": torch.from_numpy(ref_boxes.astype(np.float32)),
            "proposals": torch.from_numpy(proposals.astype(np.float32)),
            "iou_target": torch.from_numpy(iou_target.astype(np.float32)),
            "cle_target": torch.from_numpy(np.asarray(cle_target, dtype=np.float32)),
            "test_box": torch.from_numpy(test_gt.astype(np.float32)),
        }


class PairDataset(torch.utils.data.Dataset):
    """Map-style dataset of processed pairs, keyed by ``(epoch, index)`` (see ``RankBatchSampler``).

    A frame that cannot be read (missing or corrupt file) does not stop training: the pair is
    redrawn from the next attempt's generator, a warning names the file (once per file and
    process), and the sample's ``skipped_frames`` entry counts the failed reads so the trainer can
    report the total across workers and ranks. After ``max_decode_retries`` consecutive failures
    for one sample the data is clearly broken and a ``RuntimeError`` names the last file.
    """

    def __init__(
        self,
        sampler: PairSampler,
        processor: PairProcessor,
        seed: int,
        stream: int,
        max_decode_retries: int = 20,
        fixed_epoch: int | None = None,
    ) -> None:
        self.sampler = sampler
        self.processor = processor
        self.seed = int(seed)
        self.stream = int(stream)
        self.max_decode_retries = int(max_decode_retries)
        self.fixed_epoch = fixed_epoch
        self._warned: set[str] = set()

    def _warn(self, where: str, exc: BaseException) -> None:
        message = str(exc)
        if message not in self._warned:
            self._warned.add(message)
            log.warning("%s: skipping an unreadable frame (%s); the pair is redrawn", where, message)

    def __getitem__(self, key: tuple[int, int]) -> dict[str, Any]:
        epoch, index = key
        if self.fixed_epoch is not None:
            epoch = self.fixed_epoch
        skipped = 0
        last_error: BaseException | None = None
        for attempt in range(self.max_decode_retries + 1):
            rng = sample_rng(self.seed, self.stream, epoch, index, attempt)
            pair = self.sampler.draw(rng)
            seq = pair.sequence
            try:
                ref_img = seq.frame(pair.reference)
                test_img = ref_img if pair.test == pair.reference else seq.frame(pair.test)
            except (OSError, ValueError, cv2.error) as exc:
                skipped += 1
                last_error = exc
                self._warn(f"{seq.dataset or 'dataset'}/{seq.name}", exc)
                continue
            sample = self.processor(ref_img, seq.boxes[pair.reference], test_img, seq.boxes[pair.test], rng)
            sample["skipped_frames"] = torch.tensor(skipped, dtype=torch.int64)
            return sample
        raise RuntimeError(
            f"sample {index} of epoch {epoch}: {skipped} consecutive draws hit unreadable frames "
            f"(last: {last_error}); check the dataset files"
        )
