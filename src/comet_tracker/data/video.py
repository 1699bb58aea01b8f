"""Frame sources for ``comet-tracker track``: video files, image folders, sequence folders, webcams.

``open_source(source)`` understands:

* ``webcam:N``: camera ``N`` through OpenCV;
* a **sequence folder** in the ``folder`` dataset layout (``img/`` + ``groundtruth.txt`` or
  ``groundtruth_rect.txt``): its frames, plus the first ground-truth row as the default init box;
* an **image folder**: every jpg/png/... in it, in natural name order (also a folder whose frames
  are in ``img/`` without ground truth);
* a **video file** (anything OpenCV's FFmpeg backend decodes: mp4, avi, mkv, ...).

Every source yields RGB ``uint8`` HxWx3 frames, knows its frame rate (``fps``, 30 when unknown) and,
when it can, its length. :class:`VideoWriter` writes an mp4 (``mp4v``) from RGB frames;
:class:`BackgroundVideoWriter` does the same from a child process, so that the mp4 is finished (and
playable) even when the tracking process is killed.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from pathlib import Path
from typing import Any, Iterator, Optional, Sequence as Seq

import cv2
import numpy as np

from .annotations import IMAGE_EXTENSIONS, list_frames
from .sequence import read_image, to_rgb

__all__ = [
    "FrameSource",
    "VideoFileSource",
    "ImageFolderSource",
    "SequenceFolderSource",
    "WebcamSource",
    "VideoWriter",
    "BackgroundVideoWriter",
    "writing_marker",
    "open_source",
    "DEFAULT_FPS",
]

DEFAULT_FPS = 30.0


class FrameSource:
    """Iterable of RGB uint8 frames with metadata; use as a context manager or call :meth:`close`.

    Attributes:
        name: a short name (file or folder stem, ``webcam0``).
        fps: frames per second (``DEFAULT_FPS`` when the source does not say).
        num_frames: number of frames when known, else ``None`` (webcams, some containers).
        init_box: default first-frame box ``(4,)`` xywh (sequence folders), else ``None``.
        groundtruth: ``(N, 4)`` boxes of a sequence folder (NaN rows where absent), else ``None``.
    """

    name: str = ""
    fps: float = DEFAULT_FPS
    num_frames: Optional[int] = None
    init_box: Optional[np.ndarray] = None
    groundtruth: Optional[np.ndarray] = None

    def __iter__(self) -> Iterator[np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def close(self) -> None:
        """Release the underlying device or file."""

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        n = "?" if self.num_frames is None else self.num_frames
        return f"{type(self).__name__}({self.name!r}, frames={n}, fps={self.fps:g})"


class _CaptureSource(FrameSource):
    """Frames from an ``cv2.VideoCapture`` (file or camera)."""

    def __init__(self, capture: cv2.VideoCapture, name: str, what: str) -> None:
        self._cap = capture
        self._what = what
        self.name = name
        if not self._cap.isOpened():
            self._cap.release()
            raise ValueError(f"{what}: OpenCV could not open it (unsupported format, missing codec or busy device)")
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if np.isfinite(fps) and 0.0 < fps < 1000.0 else DEFAULT_FPS
        self._started = False

    def __iter__(self) -> Iterator[np.ndarray]:
        if self._started:
            raise RuntimeError(f"{self._what}: frames can be read only once; open the source again")
        self._started = True
        while True:
            ok, frame = self._cap.read()
            if not ok or frame is None:
                break
            if frame.ndim == 2:
                yield to_rgb(frame, self._what)
            else:
                yield cv2.cvtColor(frame, cv2.COLOR_BGRA2RGB if frame.shape[2] == 4 else cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self._cap.release()


class VideoFileSource(_CaptureSource):
    """A video file decoded by OpenCV."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"video file not found: {p}")
        super().__init__(cv2.VideoCapture(str(p)), p.stem, f"video file {p}")
        n = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.num_frames = n if n > 0 else None
        self.path = p


class WebcamSource(_CaptureSource):
    """Camera ``index`` (``webcam:N``); frames until the camera stops or the caller breaks."""

    def __init__(self, index: int) -> None:
        super().__init__(cv2.VideoCapture(int(index)), f"webcam{index}", f"webcam:{index}")


class ImageFolderSource(FrameSource):
    """Every image of a folder, in natural name order (``img2`` before ``img10``)."""

    def __init__(self, path: str | os.PathLike[str], frames: Optional[Seq[Path]] = None, fps: float = DEFAULT_FPS) -> None:
        p = Path(path)
        self.frames = list(frames) if frames is not None else list_frames(p, extensions=IMAGE_EXTENSIONS, what=f"image folder {p}")
        self.name = p.name if p.name != "img" else p.parent.name
        self.num_frames = len(self.frames)
        self.fps = float(fps)

    def __iter__(self) -> Iterator[np.ndarray]:
        for f in self.frames:
            yield read_image(f)


class SequenceFolderSource(ImageFolderSource):
    """A sequence folder (``img/`` + ground truth): every frame in ``img/``, plus the first
    ground-truth row as the default init box.

    Tracking needs only that first row, so every image is tracked however many ground-truth rows
    there are (an evaluation would cut the sequence to its annotated part instead).
    ``groundtruth`` holds the rows as read (NaN rows where a row is blank or marks an absent target).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        from .annotations import read_boxes
        from .folder import GT_NAMES, find_groundtruth

        p = Path(path)
        gt = find_groundtruth(p, GT_NAMES)
        if gt is None:
            raise FileNotFoundError(f"sequence folder {p}: expected ground truth {' or '.join(GT_NAMES)}")
        super().__init__(p / "img")
        self.name = p.name
        self.groundtruth_file = gt
        self.groundtruth_error: Optional[str] = None  # why the ground truth gives no init box
        try:
            self.groundtruth = read_boxes(gt)
        except ValueError as exc:  # an --init box may still start the tracker
            self.groundtruth_error = str(exc)
            return
        first = self.groundtruth[0]
        valid = bool(np.isfinite(first).all() and first[2] > 0 and first[3] > 0)
        self.init_box = first.copy() if valid else None


def open_source(source: str | os.PathLike[str]) -> FrameSource:
    """Open ``source``: ``webcam:N``, a sequence folder, an image folder or a video file (see module doc).

    Raises ``FileNotFoundError`` for a missing path or an empty folder, and ``ValueError`` for a
    malformed ``webcam:`` spec or a file OpenCV cannot decode.
    """
    text = os.fspath(source)
    if text.startswith("webcam:"):
        idx = text[len("webcam:"):]
        if not idx.isdigit():
            raise ValueError(f"source: expected webcam:N with a camera number N, got {text!r}")
        return WebcamSource(int(idx))
    p = Path(text).expanduser()
    if p.is_dir():
        from .folder import is_sequence_folder

        if is_sequence_folder(p):
            return SequenceFolderSource(p)
        if (p / "img").is_dir():
            return ImageFolderSource(p / "img")
        return ImageFolderSource(p)
    if p.is_file():
        return VideoFileSource(p)
    raise FileNotFoundError(f"source: no such video file, image folder or sequence folder: {p}")


def _frame_of_size(frame: np.ndarray, frame_size: tuple[int, int]) -> np.ndarray:
    """``frame`` as RGB uint8, or a ``ValueError`` when it is not ``frame_size`` (width, height)."""
    rgb = to_rgb(frame, "frame")
    if (rgb.shape[1], rgb.shape[0]) != frame_size:
        raise ValueError(
            f"frame: size {rgb.shape[1]}x{rgb.shape[0]} differs from the video's {frame_size[0]}x{frame_size[1]}"
        )
    return rgb


class VideoWriter:
    """mp4 writer (OpenCV ``mp4v``) for RGB uint8 frames of one fixed size."""

    def __init__(self, path: str | os.PathLike[str], fps: float, frame_size: tuple[int, int]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        fps = float(fps) if np.isfinite(fps) and fps > 0 else DEFAULT_FPS
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), fps, self.frame_size)
        if not self._writer.isOpened():
            raise RuntimeError(f"could not open {self.path} for writing an mp4v video (OpenCV without FFmpeg?)")

    def write(self, frame: np.ndarray) -> None:
        """Append one RGB uint8 frame of the writer's size."""
        rgb = _frame_of_size(frame, self.frame_size)
        self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        self._writer.release()

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def writing_marker(path: str | os.PathLike[str]) -> Path:
    """``.<name>.writing`` beside a video that a :class:`BackgroundVideoWriter` is still finishing."""
    p = Path(path)
    return p.with_name(f".{p.name}.writing")


def _background_writer_main(conn: Any, path: str, fps: float, frame_size: tuple[int, int]) -> None:
    """Child process: frames (RGB bytes) from ``conn`` into an mp4 until an empty message or EOF.

    It leaves the parent's process group (``setsid``) and ignores SIGINT, so a Ctrl-C or a kill of
    the parent's group does not stop it half-way; at EOF (the parent closed, crashed or was killed)
    it finishes the file, which makes every frame it received playable, then removes the marker.
    """
    try:
        os.setsid()
    except (AttributeError, OSError):  # not POSIX, or already a group leader
        pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    marker = writing_marker(path)
    try:
        writer = VideoWriter(path, fps, frame_size)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(f"{type(exc).__name__}: {exc}")
        marker.unlink(missing_ok=True)
        return
    conn.send("")
    w, h = writer.frame_size
    try:
        while True:
            try:
                data = conn.recv_bytes()
            except (EOFError, OSError):
                break
            if not data:
                break
            frame = np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)
            writer.write(frame)
    finally:
        writer.close()
        marker.unlink(missing_ok=True)
        try:
            conn.send("closed")
        except (BrokenPipeError, OSError):
            pass


class BackgroundVideoWriter:
    """:class:`VideoWriter` in a child process: the mp4 survives a kill of the tracking process.

    An mp4 is playable only once its index is written at the end, and a SIGKILL'ed process writes
    nothing more. Here the encoder runs in a spawned child that finishes the file when the pipe
    closes, however the parent ended; until then ``writing_marker(path)`` exists. Encoding also runs
    beside tracking instead of inside each frame's time. ``write`` blocks only when the child falls
    a pipe buffer behind, so memory stays bounded.
    """

    def __init__(self, path: str | os.PathLike[str], fps: float, frame_size: tuple[int, int],
                 start_timeout: float = 60.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        marker = writing_marker(self.path)
        marker.write_text(f"{os.getpid()}\n")
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_background_writer_main, args=(child, str(self.path), float(fps), self.frame_size),
                                 name="comet-tracker-video", daemon=False)
        self._proc.start()
        child.close()
        if not self._conn.poll(start_timeout):
            self._proc.terminate()
            marker.unlink(missing_ok=True)
            raise RuntimeError(f"{self.path}: the video writer process did not start within {start_timeout:.0f} s")
        try:
            error = self._conn.recv()
        except EOFError:
            error = f"the video writer process exited (code {self._proc.exitcode})"
        if error:
            self._proc.join()
            marker.unlink(missing_ok=True)
            raise RuntimeError(error)
        self._closed = False

    def write(self, frame: np.ndarray) -> None:
        """Send one RGB uint8 frame of the writer's size to the encoder."""
        if self._closed:
            raise RuntimeError(f"{self.path}: write() after close()")
        rgb = _frame_of_size(frame, self.frame_size)
        try:
            self._conn.send_bytes(memoryview(np.ascontiguousarray(rgb)).cast("B"))
        except (BrokenPipeError, OSError) as exc:
            raise RuntimeError(f"{self.path}: the video writer process is gone (exit code {self._proc.exitcode})") from exc

    def close(self, timeout: float = 120.0) -> None:
        """Finish the file and wait for the encoder (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._conn.send_bytes(b"")
        except (BrokenPipeError, OSError):
            pass
        deadline = time.monotonic() + timeout
        while self._proc.is_alive() and time.monotonic() < deadline:
            self._proc.join(0.2)
        self._conn.close()
        if self._proc.is_alive():
            raise RuntimeError(f"{self.path}: the video writer did not finish within {timeout:.0f} s")

    def __enter__(self) -> "BackgroundVideoWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
