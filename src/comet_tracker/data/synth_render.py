"""Frames of a generated sequence: :class:`SequenceRenderer` draws frame ``k`` of a plan alone.

A frame is the sequence's background warped by the frame's homography, then wakes, the target and the
distractors (far to near), occluders, camera motion blur and defocus, tone (illumination, white
balance, gamma, haze, cloud shadows), sensor noise and JPEG artefacts. Per-frame randomness comes from
the frame's own generator stream (``seed``, ``0xF0``, ``k``), so any frame renders bit-for-bit the same
without the frames before it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import cv2
import numpy as np

from . import backgrounds as bg
from .synth_background import sequence_background
from .synth_motion import smoothstep
from .synth_objects import project_vertices, shade_colours, visible_faces
from .synth_raster import apply_homography, line_kernel, part_hulls, render_layer

if TYPE_CHECKING:  # pragma: no cover
    from .synth_occluders import Occluder
    from .synth_plan import Actor, SequencePlan

__all__ = ["SequenceRenderer"]


class SequenceRenderer:
    """``renderer(k)``: frame ``k`` (RGB uint8, H x W x 3) of ``plan``; ``actor_boxes`` are the
    unclipped frame boxes of the target and each distractor (:attr:`.synth_labels.Labels.actor_frame_boxes`),
    used to skip what is far off the frame."""

    def __init__(self, plan: "SequencePlan", actor_boxes: Sequence[np.ndarray]) -> None:
        self.plan = plan
        self.actor_boxes = list(actor_boxes)

    def background(self) -> tuple[np.ndarray, np.ndarray]:
        """(source image, 3x3 source->world-image transform), built once per sequence and cached."""
        return sequence_background(self.plan)

    def __call__(self, k: int) -> np.ndarray:
        p = self.plan
        if not 0 <= k < p.n:
            raise IndexError(f"frame {k} out of range ({p.n} frames)")
        frame = self._warp_background(k)
        self._draw_objects(frame, k)
        frame = self._camera_blur(frame, k)
        frame = self._tone(frame, k)
        return self._sensor(frame, k)

    # ---------------------------------------------------------------------------------------------
    def _warp_background(self, k: int) -> np.ndarray:
        W, H = self.plan.W, self.plan.H
        src, B = self.background()
        M = self.plan.Hs[k] @ B
        affine = abs(M[2, 0]) < 1e-12 and abs(M[2, 1]) < 1e-12
        if affine:
            return cv2.warpAffine(
                src, M[:2] / M[2, 2], (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
            )
        return cv2.warpPerspective(src, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)

    def _draw_objects(self, frame: np.ndarray, k: int) -> None:
        """Wakes first (they lie on the water under every boat), then actors far to near, then occluders."""
        p = self.plan
        W, H = p.W, p.H
        actors = [p.target] + p.distractors
        boxes = self.actor_boxes
        margin = 0.5 * max(W, H)
        in_view = [
            i
            for i, b in enumerate(boxes)
            if b[k, 2] > -margin and b[k, 3] > -margin and b[k, 0] < W + margin and b[k, 1] < H + margin
        ]
        for i in in_view:
            if p.wakes and actors[i].model.cls in ("boat", "wakeboarder"):
                self._draw_wake(frame, actors[i], k)
        order = sorted(in_view, key=lambda i: actors[i].pos[k + p.pre, 1])
        for i in order:
            self._draw_actor(frame, actors[i], k, boxes[i][k])
        for o in p.occluders:
            self._draw_occluder(frame, o, k)

    def _camera_blur(self, frame: np.ndarray, k: int) -> np.ndarray:
        """Motion blur along the background's image velocity at the frame centre, then defocus."""
        p = self.plan
        if p.exposure > 0 or p.defocus > 0:
            kern = None
            if p.exposure > 0:
                v = self._image_velocity(np.array([[p.W / 2, p.H / 2]]), k, world=False)[0]
                kern = line_kernel(*(v * p.exposure))
            if kern is not None:
                frame = cv2.filter2D(frame, -1, kern, borderType=cv2.BORDER_REFLECT_101)
            if p.defocus > 0:
                frame = cv2.GaussianBlur(frame, (0, 0), p.defocus)
        return frame

    def _sensor(self, frame: np.ndarray, k: int) -> np.ndarray:
        """Sensor noise (a shifted window of a fixed field, from the frame's own stream) and JPEG."""
        p = self.plan
        W, H = p.W, p.H
        frng = np.random.default_rng(np.random.SeedSequence([p.seed, 0xF0, k]))
        noise = bg.noise_field(H + 64, W + 64)
        if p.noise_sigma > 0:
            oy, ox = int(frng.integers(0, 64)), int(frng.integers(0, 64))
            win = noise[oy : oy + H, ox : ox + W]
            sigma = p.noise_sigma * frng.uniform(0.9, 1.1)
            frame = cv2.addWeighted(frame, 1.0, win, sigma / 32.0, 0.0, dtype=cv2.CV_8U)
        if p.jpeg:
            ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, p.jpeg])
            if ok:
                frame = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        return frame

    # ---------------------------------------------------------------------------------------------
    def _image_velocity(self, pts: np.ndarray, k: int, world: bool) -> np.ndarray:
        """Frame-pixel displacement per frame of points fixed in the world (given in frame or world px)."""
        p = self.plan
        k0, k1 = max(0, k - 1), min(p.n - 1, k + 1)
        if k1 == k0:
            return np.zeros_like(pts)
        wp = pts if world else apply_homography(np.linalg.inv(p.Hs[k]), pts)
        return (apply_homography(p.Hs[k1], wp) - apply_homography(p.Hs[k0], wp)) / (k1 - k0)

    def _draw_actor(self, frame: np.ndarray, a: "Actor", k: int, box: np.ndarray) -> None:
        """One object: its visible faces shaded by the sun, its cast shadow, its own motion blur."""
        p = self.plan
        idx = k + p.pre
        model = a.model
        Hk = p.Hs[k]
        # Skip objects whose body and shadow (at most a few heights long) are all off the frame.
        reach = 2 + (3.0 * model.height * p.gsd * float(np.exp(p.cam_logz[k])) if p.shadow_alpha > 0 else 0.0)
        if box[2] < -reach or box[3] < -reach or box[0] > p.W + reach or box[1] > p.H + reach:
            return
        local = model.local_vertices(None if a.phase is None else a.phase[idx])
        wv = project_vertices(local, a.pos[idx : idx + 1], a.heading[idx : idx + 1], p.gsd, p.tilt)[0]
        fv = apply_homography(Hk, wv)
        h = float(a.heading[idx])
        vis = np.flatnonzero(visible_faces(model, h, p.tilt))
        flat = getattr(model, "flat", False)
        c, s = math.cos(h), math.sin(h)
        polys = [fv[model.faces[i][0]] for i in vis]
        colours = (model.face_rgb if flat else shade_colours(model, h, p.sun, p.ambient))[vis]
        shadows: list[np.ndarray] = []
        if p.shadow_alpha > 0 and not flat:
            sdx, sdy = -p.sun[0] / max(p.sun[2], 0.25), -p.sun[1] / max(p.sun[2], 0.25)
            lx, ly, lz = local[..., 0], local[..., 1], local[..., 2]
            gx = c * lx - s * ly + lz * sdx
            gy = s * lx + c * ly + lz * sdy
            sw = np.stack([a.pos[idx, 0] + p.gsd * gx, a.pos[idx, 1] + p.gsd * gy * math.cos(p.tilt)], 1)
            sf = apply_homography(Hk, sw)
            shadows = part_hulls(sf, model)  # the shadow of each convex part is convex too
        kern = None
        if p.exposure > 0:
            # Object blur: its own motion relative to the ground under it (the camera part is global).
            k0, k1 = max(0, k - 1), min(p.n - 1, k + 1)
            if k1 > k0:
                p0 = apply_homography(Hk, a.pos[k0 + p.pre][None])[0]
                p1 = apply_homography(Hk, a.pos[k1 + p.pre][None])[0]
                v = (p1 - p0) / (k1 - k0)
                kern = line_kernel(*(v * p.exposure))
        hulls = part_hulls(fv, model)
        ox, oy = a.texture_offset
        # Paint, dirt and reflections vary over a few pixels; per-pixel noise would look like sandpaper.
        tex = bg.smooth_noise_field(p.H + 64, p.W + 64, 1.0)[oy:, ox:]
        render_layer(frame, polys, colours, shadows, p.shadow_alpha, kern, model.texture, tex, silhouette=hulls)

    def _draw_wake(self, frame: np.ndarray, a: "Actor", k: int) -> None:
        """Foam trail behind a boat (or a rider's spray) from its own recent track, plus the Kelvin arms."""
        p = self.plan
        idx = k + p.pre
        fps = p.config.fps
        rider = a.model.cls == "wakeboarder"
        life = (1.2 if rider else 2.5) * fps
        hist = int(min(p.pre + k, life))
        if hist < 4 or a.speed[idx] < 1.0:
            return
        steps = np.arange(idx, idx - hist - 1, -2)  # newest first
        head = np.stack([np.cos(a.heading[steps]), np.sin(a.heading[steps])], 1)
        nrm = np.stack([-head[:, 1], head[:, 0]], 1)
        ct = math.cos(p.tilt)
        back = (0.1 if rider else 0.45) * a.model.length
        to_img = np.array([1.0, ct]) * p.gsd
        stern = a.pos[steps] - back * head * to_img
        age = (idx - steps) / life
        beam = 0.5 if rider else a.model.width
        half = 0.5 * beam * (0.6 + 1.6 * age)
        left = stern + (half[:, None] * nrm) * to_img
        right = stern - (half[:, None] * nrm) * to_img
        Hk = p.Hs[k]
        lf, rf = apply_homography(Hk, left), apply_homography(Hk, right)
        arms_f = []
        if not rider:
            spread = np.cumsum(np.r_[0.0, np.diff(age)] * life / fps * a.speed[steps]) * math.tan(math.radians(19.5))
            spread = np.maximum(spread, half)
            arms_f = [apply_homography(Hk, stern + sgn * (spread[:, None] * nrm) * to_img) for sgn in (1, -1)]
        allp = np.vstack([lf, rf] + arms_f)
        W, H = p.W, p.H
        x0, y0 = np.floor(allp.min(0)).astype(int) - 2
        x1, y1 = np.ceil(allp.max(0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 - x0 < 2 or y1 - y0 < 2:
            return
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        off = np.array([x0, y0], np.float64)
        fx = lambda pts: np.round((pts - off - 0.5) * 16).astype(np.int32)  # noqa: E731
        strength = 0.55 if rider else 0.8
        lq, rq = fx(lf), fx(rf)
        for i in range(len(steps) - 2, -1, -1):  # oldest first, so fresher foam lies on top
            level = int(255 * strength * (1 - age[i]) ** 2)
            if level <= 0:
                continue
            quad = np.array([lq[i], lq[i + 1], rq[i + 1], rq[i]])
            cv2.fillConvexPoly(mask, quad, level, cv2.LINE_AA, shift=4)
        for arm in arms_f:
            q = fx(arm)
            for g0 in range(0, len(q) - 1, 4):
                level = int(255 * 0.4 * (1 - age[g0]) ** 1.5)
                if level > 0:
                    cv2.polylines(mask, [q[g0 : g0 + 5]], False, level, 1, cv2.LINE_AA, shift=4)
        alpha = mask.astype(np.float32) * np.float32(1.0 / 255.0)
        ox, oy = a.texture_offset
        foam_noise = bg.smooth_noise_field(p.H + 64, p.W + 64)
        nz = foam_noise[oy : oy + mask.shape[0], ox : ox + mask.shape[1], 0]
        if nz.shape == alpha.shape:
            alpha *= np.clip(0.7 + nz.astype(np.float32) / 48.0, 0.15, 1.0)  # foam breaks up into streaks
        roi = frame[y0:y1, x0:x1].astype(np.float32)
        foam = np.array([236, 240, 242], np.float32)
        roi += (foam - roi) * alpha[..., None]
        frame[y0:y1, x0:x1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)

    def _draw_occluder(self, frame: np.ndarray, o: "Occluder", k: int) -> None:
        """A tree crown or bridge with its cast shadow, unless it is far off the frame."""
        p = self.plan
        Hk = p.Hs[k]
        polys = [apply_homography(Hk, q) for q in o.polys]
        allp = np.vstack(polys)
        if (
            allp[:, 0].max() < -40
            or allp[:, 1].max() < -40
            or allp[:, 0].min() > p.W + 40
            or allp[:, 1].min() > p.H + 40
        ):
            return
        shadows = []
        if p.shadow_alpha > 0:
            cast = o.polys[:1] if o.kind == "bridge" else o.polys  # a bridge's rails fall inside its deck's shadow
            shadows = [apply_homography(Hk, q + o.shadow_offset) for q in cast]
        ox, oy = o.texture_offset
        # Leaf clumps and concrete stains are blotchy, not pixel noise: a low-passed field.
        blotches = bg.smooth_noise_field(p.H + 64, p.W + 64, 1.5)
        render_layer(frame, polys, o.colours, shadows, p.shadow_alpha, None, o.texture, blotches[oy:, ox:])

    def _tone(self, frame: np.ndarray, k: int) -> np.ndarray:
        """Cloud shadows drifting with the wind, then gain, white balance, gamma and haze as one LUT."""
        p = self.plan
        g = float(p.gain[k])
        if g == 1.0 and p.haze == 0 and np.all(p.white == 1.0) and p.gamma == 1.0 and p.clouds is None:
            return frame
        if p.clouds is not None:
            size, wind, strength, tex, bias = p.clouds
            gh, gw = max(2, p.H // 8), max(2, p.W // 8)
            ys, xs = np.mgrid[0:gh, 0:gw].astype(np.float64)
            pts = np.stack([(xs + 0.5) * p.W / gw, (ys + 0.5) * p.H / gh], -1).reshape(-1, 2)
            wp = apply_homography(np.linalg.inv(p.Hs[k]), pts) - wind * k
            u = (wp / size * tex.shape[0]) % tex.shape[0]
            mx, my = u[:, 0].astype(np.float32).reshape(gh, gw), u[:, 1].astype(np.float32).reshape(gh, gw)
            c = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            shade = 1.0 - strength * smoothstep((c + bias) * 2.0)
            gmap = cv2.resize(shade.astype(np.float32), (p.W, p.H), interpolation=cv2.INTER_LINEAR)
            gm = np.clip(gmap * 128.0, 0, 255).astype(np.uint8)
            frame = cv2.multiply(frame, cv2.merge([gm, gm, gm]), scale=1.0 / 128.0)
        x = np.arange(256, dtype=np.float64) / 255.0
        lut = np.empty((256, 1, 3), np.uint8)
        for ch in range(3):
            y = np.power(x, p.gamma) * g * p.white[ch]
            y = y * (1 - p.haze) + p.haze * p.haze_rgb[ch] / 255.0
            lut[:, 0, ch] = np.clip(y * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return cv2.LUT(frame, lut)
