"""The skeleton video of `lift_video`: each frame's 2D keypoints beside its 3D pose, in H.264.

Layout (`layout`): the video's frame (or, without a video, a blank canvas) scaled down to at
most `MAX_HEIGHT` px high (never up), and beside it two square panels as high: the 3D pose
seen from the camera's side and from the side (orthographic, pelvis-centred, `PANEL_SPAN_MM`
tall). Filled-in joints are hollow orange circles. Width and height are even (yuv420p).

Encoding (`open_writer`): H.264 (libx264, `H264_PRESET`, `H264_CRF`) by the ffmpeg that
imageio-ffmpeg ships in its wheel, fed yuv420p frames through a pipe: half the bytes of BGR,
and ffmpeg encodes in its own process while Python draws the next frame. The frame buffer is
restored and converted to yuv420p only where the last frame and this one drew
(`IncrementalI420`; the same bytes as a whole frame's conversion). Without
imageio-ffmpeg, OpenCV's MPEG-4 Part 2 (mp4v) at the same size, with a one-line warning (a
file several times larger). The costs are in BENCHMARKS.md ("lift_video's speed").
"""

from __future__ import annotations

import contextlib
import dataclasses
import fractions
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from epoch_jax.geometry import skeleton
from epoch_jax.runtime import errors

if TYPE_CHECKING:  # for annotations only: `lift_video`'s video process imports no JAX
    from epoch_jax.geometry.camera import Camera

# The video's height at most: a preview whose 10,000 frames encode in seconds on two cores
# (a 1080p frame and its panels at 1080 px made 4,080 x 1,080 frames, 193 s for 10,000).
MAX_HEIGHT = 360
# Height of the 3D panels in mm (a standing person with room to spare).
PANEL_SPAN_MM = 2400.0
# libx264's speed / size trade-off, measured on 1,000 frames of the blank-canvas layout at
# 360 px (BENCHMARKS.md, "lift_video's speed"): ffmpeg's CPU per frame and bytes per frame
# ultrafast CRF 26 ~1.7 ms, 3.9 KB; superfast CRF 23 ~2.5 ms, 2.7 KB; veryfast ~3.3 ms,
# 1.2 KB (mp4v at 4,080 x 1,080: 25 KB). Encoding is most of the video's time: the fastest.
H264_PRESET = "ultrafast"
H264_CRF = 26
FALLBACK_FOURCC = "mp4v"
# Colours (BGR) as viz's: tab:blue left, tab:red right, dark grey centre; tab:orange filled.
_LEFT, _RIGHT, _CENTER = (180, 119, 31), (40, 39, 214), (70, 70, 70)
_FILLED = (14, 127, 255)
CANVAS = 235  # the background grey of the 3D panels and the video-less canvas


def encoder_threads() -> int:
    """ffmpeg's encoding threads: the cores but one, which draws the frames (on 2 cores one
    thread spent less CPU per frame than x264's own choice, for the same bytes: BENCHMARKS.md,
    "lift_video's speed")."""
    return max(1, (os.cpu_count() or 2) - 1)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where things go in a video frame: the input frame scaled by `scale` to `image` (w, h)
    px at the left, two `panel` px squares beside it; `size` (w, h) the whole frame."""

    scale: float
    image: tuple[int, int]
    panel: int
    size: tuple[int, int]


def layout(image_size, max_height: int | None = None) -> Layout:
    """The `Layout` of a video whose frames are `image_size` (W, H) px (module docstring;
    `max_height` None: `MAX_HEIGHT`)."""
    W, H = (int(v) for v in image_size)
    scale = min(1.0, (MAX_HEIGHT if max_height is None else max_height) / H)
    h = max(2, round(H * scale))
    h -= h % 2
    w = max(1, round(W * scale))
    width = w + 2 * h
    return Layout(scale, (w, h), h, (width + width % 2, h))


def _colors():
    left, right = set(skeleton.JOINTS_LEFT), set(skeleton.JOINTS_RIGHT)
    return [_LEFT if c in left else _RIGHT if c in right else _CENTER for c, _ in skeleton.BONES]


def pixels(uv: np.ndarray) -> np.ndarray:
    """(..., 2) float px -> (..., 2) int32 px: rounded, NaN and far-off points at +-1e4 px
    (outside any frame; OpenCV's coordinates must be integers)."""
    return np.round(np.nan_to_num(uv, nan=-1e4).clip(-1e4, 1e4)).astype(np.int32)


def _draw_points(canvas: np.ndarray, pts: list, filled: list, thick: int, colors: list) -> None:
    """Bones (cv2.line, `colors` per bone: `_colors`) and joints of one pose, (17, 2) int px
    as lists (`pixels`), on a BGR canvas, in place; filled-in joints as hollow orange
    circles."""
    for (c, p), color in zip(skeleton.BONES, colors):
        cv2.line(canvas, pts[p], pts[c], color, thick, cv2.LINE_AA)
    r = thick + 1
    for j, pt in enumerate(pts):
        if filled[j]:
            cv2.circle(canvas, pt, r + 1, _FILLED, max(1, thick // 2 + 1), cv2.LINE_AA)
        else:
            cv2.circle(canvas, pt, r, _CENTER, -1, cv2.LINE_AA)


def view_axes(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(right, forward): the camera's horizontal right and viewing directions in the world."""
    R = np.asarray(cam.R, np.float64)
    right = np.array([R[0, 0], R[0, 1], 0.0])
    right /= max(np.linalg.norm(right), 1e-9)
    forward = np.cross([0.0, 0.0, 1.0], right)
    return right, forward


def _label(img: np.ndarray, text: str, color=(0, 0, 0)) -> None:
    size = img.shape[0]
    font = max(0.25, size / 600)
    cv2.putText(img, text, (3, int(12 * font / 0.4)), cv2.FONT_HERSHEY_SIMPLEX, font, color, 1)


def panel_uv(pose_world, axis: np.ndarray, size: int) -> np.ndarray:
    """(..., 17, 3) world poses -> (..., 17, 2) px of a 3D panel's orthographic view on a
    (size, size) square: horizontal `axis`, z up, pelvis-centred, `PANEL_SPAN_MM` tall."""
    pose = np.asarray(pose_world, np.float64)
    rel = pose - pose[..., skeleton.ROOT : skeleton.ROOT + 1, :]
    return np.stack([rel @ axis, -rel[..., 2]], axis=-1) * (size / PANEL_SPAN_MM) + size / 2.0


def panel_thickness(size: int) -> int:
    """The bones' thickness in px on a `size` px panel."""
    return max(1, round(size / 160))


def _ffmpeg_command(exe: str, path: Path, size: tuple[int, int], fps: float) -> list[str]:
    rate = str(fractions.Fraction(fps).limit_denominator(1001))
    return [
        exe, "-y", "-nostdin", "-loglevel", "error",
        "-f", "rawvideo", "-pix_fmt", "yuv420p", "-s", f"{size[0]}x{size[1]}", "-r", rate,
        "-i", "-", "-an",
        "-c:v", "libx264", "-preset", H264_PRESET, "-crf", str(H264_CRF),
        "-threads", str(encoder_threads()), "-pix_fmt", "yuv420p",
        str(path),
    ]  # fmt: skip


@contextlib.contextmanager
def open_writer(path: Path, size: tuple[int, int], fps: float):
    """A function that appends one (h, w, 3) BGR uint8 frame to the video at `path` (module
    docstring), closed at the block's end. A failed write is a `RunFailure` naming the file."""
    with _open_writer(path, size, fps) as (write, _):
        yield write


@contextlib.contextmanager
def _open_writer(path: Path, size: tuple[int, int], fps: float):
    """`open_writer`'s (write a BGR frame, write an (h * 3 / 2, w) I420 frame); the second is
    None for the mp4v fallback, which takes BGR."""
    try:
        import imageio_ffmpeg  # on use: without it, the fallback below
    except ImportError:
        imageio_ffmpeg = None
    if imageio_ffmpeg is None:
        sys.stderr.write(
            f"warning: imageio-ffmpeg is not installed, so {path.name} is MPEG-4 Part 2 "
            "(mp4v, several times larger than H.264): pip install imageio-ffmpeg\n"
        )
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*FALLBACK_FOURCC), fps, size)
        if not writer.isOpened():
            raise errors.RunFailure(f"{path}: OpenCV cannot write an {FALLBACK_FOURCC} video")
        try:
            yield writer.write, None
        finally:
            writer.release()
        return
    # Our own pipe to the wheel's ffmpeg rather than imageio_ffmpeg.write_frames: that one
    # starts ffmpeg with a preexec_fn, i.e. a fork, which JAX warns about in a process that
    # has imported it; a plain Popen execs directly.
    cmd = _ffmpeg_command(imageio_ffmpeg.get_ffmpeg_exe(), path, size, fps)
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=log)

        def write_i420(frame: np.ndarray) -> None:
            proc.stdin.write(frame.data)

        def write(frame: np.ndarray) -> None:
            write_i420(cv2.cvtColor(frame, cv2.COLOR_BGR2YUV_I420))

        failed = None
        try:
            yield write, write_i420
        except BrokenPipeError:  # ffmpeg stopped: its log says why
            failed = "ffmpeg stopped"
        finally:
            with contextlib.suppress(BrokenPipeError):
                proc.stdin.close()
            code = proc.wait()
        if failed or code != 0:
            log.seek(0)
            text = log.read().decode("utf-8", "replace").strip().splitlines()
            why = text[-1] if text else f"exit status {code}"
            raise errors.RunFailure(f"{path}: ffmpeg could not write the video: {why}")


# OpenCV converts rows in runs of 64 px with SIMD, the rest several times slower per px
# (opencv-python 5.1: 11 us for 300 x 128 px, 68 us for 300 x 112); the frame is even.
_CONVERT_ALIGN = 64


class IncrementalI420:
    """The I420 image (`cv2.COLOR_BGR2YUV_I420`, (H * 3 / 2, W) uint8) of a BGR frame buffer
    that changes only in known rectangles: `update(rects)` converts those alone (even-aligned,
    so that each 2 x 2 chroma block is converted whole, as in the whole frame's conversion:
    the same bytes). The skeletons cover ~a fifth of a frame; converting the whole frame was a
    fifth of the video's drawing time (BENCHMARKS.md, "lift_video's speed")."""

    def __init__(self, bgr: np.ndarray):
        self.bgr = bgr
        H, W = bgr.shape[:2]
        self.image = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420)
        flat = self.image.reshape(-1)
        self._planes = (
            flat[: H * W].reshape(H, W),
            flat[H * W : H * W * 5 // 4].reshape(H // 2, W // 2),
            flat[H * W * 5 // 4 :].reshape(H // 2, W // 2),
        )

    def refresh(self) -> None:
        """Convert the whole frame (after a change anywhere)."""
        cv2.cvtColor(self.bgr, cv2.COLOR_BGR2YUV_I420, dst=self.image)

    def update(self, rects) -> None:
        """Convert the (x0, y0, x1, y1) px rectangles (x1, y1 excluded) of the BGR buffer."""
        H, W = self.bgr.shape[:2]
        Y, U, V = self._planes
        a = _CONVERT_ALIGN
        for x0, y0, x1, y1 in rects:
            x0, y0 = max(0, x0) // a * a, max(0, y0) & ~1
            x1, y1 = min(W, -(-x1 // a) * a), min(H, (y1 + 1) & ~1)
            if x1 <= x0 or y1 <= y0:
                continue
            h, w = y1 - y0, x1 - x0
            part = cv2.cvtColor(
                np.ascontiguousarray(self.bgr[y0:y1, x0:x1]), cv2.COLOR_BGR2YUV_I420
            )
            part = part.reshape(-1)
            Y[y0:y1, x0:x1] = part[: h * w].reshape(h, w)
            U[y0 // 2 : y1 // 2, x0 // 2 : x1 // 2] = part[h * w : h * w * 5 // 4].reshape(
                h // 2, w // 2
            )
            V[y0 // 2 : y1 // 2, x0 // 2 : x1 // 2] = part[h * w * 5 // 4 :].reshape(h // 2, w // 2)


def _extent(pts: list, thick: int, x0: int, y0: int, x1: int, y1: int) -> tuple[int, ...]:
    """The rectangle (x0, y0, x1, y1) of a view at (x0, y0)-(x1, y1) in the frame that
    `_draw_points` of `pts` (view px) with bones `thick` can touch: the points' box grown by
    the joints' circles, the line width and antialiasing, clipped to the view."""
    m = 2 * thick + 6  # circle radius thick + 2 plus its stroke, half a line, 1 px of AA, spare
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    return (
        max(x0, x0 + min(xs) - m), max(y0, y0 + min(ys) - m),
        min(x1, x0 + max(xs) + m + 1), min(y1, y0 + max(ys) + m + 1),
    )  # fmt: skip


def render(
    path: Path,
    result: dict,
    cam: Camera,
    frames: Iterable[np.ndarray] | None,
    fps: float,
    progress: Callable[[int], None],
) -> Layout:
    """The skeleton video (module docstring) of a lifted track: `result` as `lift_video`
    writes it (`image_size`, `valid` (T,), `x2d` (T, 17, 2) px, `pose_world` (T, 17, 3) mm,
    `filled` (T, 17)); `frames` the video's BGR frames, or None for a blank canvas.
    `progress(1)` after each frame. Returns the layout."""
    return render_axes(path, result, view_axes(cam), frames, fps, progress)


def render_file(path: Path, result: dict, axes, video, fps: float) -> Layout:
    """`render` with the camera's `view_axes` given and a progress bar on stderr; `video`:
    None (a blank canvas) or an object whose `frames()` yields the video's BGR frames
    (`data.video_files.VideoInfo`). What `lift_video` runs in its video process: the
    arguments pickle without JAX."""
    from tqdm import tqdm  # on use: the bar of this process only

    frames = video.frames() if video is not None else None
    with tqdm(total=len(result["valid"]), desc="rendering", unit="frame", disable=None) as bar:
        return render_axes(path, result, axes, frames, fps, bar.update)


def render_axes(
    path: Path, result: dict, axes, frames, fps: float, progress, incremental: bool = True
) -> Layout:
    """`render` with the camera's (right, forward) `view_axes` in place of the camera.
    `incremental` False: each frame copied and converted whole (the reference of the
    incremental conversion's bytes, `IncrementalI420`)."""
    lay = layout(result["image_size"])
    (iw, ih), P, (W, H) = lay.image, lay.panel, lay.size
    right, forward = axes
    thick, panel_thick, colors = max(1, round(ih / 240)), panel_thickness(P), _colors()
    # The background with the panels' labels, copied into the frame buffer each frame.
    template = np.full((H, W, 3), CANVAS, np.uint8)
    _label(template[:, iw : iw + P], "3D front")
    _label(template[:, iw + P : iw + 2 * P], "3D side")
    blank = template.copy()
    _label(blank[:ih, :iw], "no person", (0, 0, 255))
    buf = template.copy()
    source = iter(frames) if frames is not None else None
    valid = np.asarray(result["valid"], bool)
    # Every frame's pixels at once, as lists (numpy's per-call cost was a third of the
    # drawing), rounded as one frame's would be (`pixels`).
    ok_rows = np.flatnonzero(valid)
    world = np.asarray(result["pose_world"])[ok_rows]
    image_px = pixels(np.asarray(result["x2d"])[ok_rows] * lay.scale).tolist()
    front_px = pixels(panel_uv(world, right, P)).tolist()
    side_px = pixels(panel_uv(world, forward, P)).tolist()
    filled = np.asarray(result["filled"], bool)[ok_rows].tolist()
    row = dict(zip(ok_rows.tolist(), range(len(ok_rows))))
    front, side = buf[:P, iw : iw + P], buf[:P, iw + P : iw + 2 * P]
    with _open_writer(path, lay.size, fps) as (write, write_i420):
        yuv = IncrementalI420(buf) if incremental and write_i420 is not None else None
        base, dirty = template, []  # what buf holds outside `dirty`, the last frame's drawing
        for t in range(len(valid)):
            k = row.get(t)
            want = template if k is not None else blank
            if yuv is None or want is not base:  # whole
                np.copyto(buf, want)
                base, dirty, whole = want, [], True
            else:  # only where the last frame drew
                for x0, y0, x1, y1 in dirty:
                    buf[y0:y1, x0:x1] = base[y0:y1, x0:x1]
                whole = False
            drawn = []
            if source is not None:
                frame = next(source)
                if frame.shape[:2] != (ih, iw):
                    frame = cv2.resize(frame, (iw, ih), interpolation=cv2.INTER_AREA)
                buf[:ih, :iw] = frame
                if k is None:
                    _label(buf[:ih, :iw], "no person", (0, 0, 255))
                drawn.append((0, 0, iw, ih))
            if k is not None:
                _draw_points(buf[:ih, :iw], image_px[k], filled[k], thick, colors)
                _draw_points(front, front_px[k], filled[k], panel_thick, colors)
                _draw_points(side, side_px[k], filled[k], panel_thick, colors)
                if yuv is not None:
                    drawn.append(_extent(image_px[k], thick, 0, 0, iw, ih))
                    drawn.append(_extent(front_px[k], panel_thick, iw, 0, iw + P, P))
                    drawn.append(_extent(side_px[k], panel_thick, iw + P, 0, iw + 2 * P, P))
            if yuv is None:
                write(buf)
            else:
                if whole:
                    yuv.refresh()
                else:  # the last frame's drawing (now the background again) and this one's
                    yuv.update(dirty + drawn)
                write_i420(yuv.image)
            dirty = drawn
            progress(1)
    return lay
