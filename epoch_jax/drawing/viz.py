"""Skeleton plots and evaluation figures (matplotlib, written as PNG).

Figures are built with `matplotlib.figure.Figure` and saved through the Agg canvas, never
through `pyplot`: nothing here touches matplotlib's global state or backend, so plotting works
headless and from several threads. Poses are H36M-17 (VideoPose3D order): 2D in pixels (image
coordinates, y down), 3D in the canonical world frame (mm, z up). Bones and left/right sides
come from `epoch_jax.geometry.skeleton`.

Loss curves belong to training (`training/`), not here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from epoch_jax.geometry import skeleton

# Side colours (matplotlib's default cycle blue / red, a neutral grey for the spine and head),
# used by every skeleton plot so that left and right read the same everywhere.
LEFT_COLOR = "tab:blue"
RIGHT_COLOR = "tab:red"
CENTER_COLOR = "0.25"
GT_COLOR = "0.55"  # ground truth drawn under the prediction, dashed
JUMP_COLOR = "tab:orange"  # frames whose keypoints jumped (a cut), in the video summary
# Azimuth (degrees) of the default front view: looking along +y of the world, i.e. at a
# subject facing -y. Used when no camera gives the viewing direction.
DEFAULT_FRONT_AZIM = -90.0
VIEW_ELEV = 10.0  # slightly above the subject, enough to see the feet's depth order


def bone_colors() -> tuple[str, ...]:
    """One colour per bone of `skeleton.BONES`: left, right or centre (by the child joint)."""
    left, right = set(skeleton.JOINTS_LEFT), set(skeleton.JOINTS_RIGHT)
    return tuple(
        LEFT_COLOR if c in left else RIGHT_COLOR if c in right else CENTER_COLOR
        for c, _ in skeleton.BONES
    )


def _check_pose(name: str, pose, dim: int) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (skeleton.NUM_JOINTS, dim):
        raise ValueError(f"{name}: expected shape ({skeleton.NUM_JOINTS}, {dim}), got {pose.shape}")
    return pose


def plot_skeleton_2d(ax, x2d, *, color=None, linestyle="-", alpha=1.0, invert_y=True) -> None:
    """Draw one 2D pose on a 2D axes.

    Args:
      ax: a matplotlib 2D axes.
      x2d: (17, 2) pixels (image coordinates: u right, v down).
      color: one colour for every bone; None colours by side (`bone_colors`).
      linestyle, alpha: passed to the bone lines.
      invert_y: flip the axis so that v grows downwards, as in the image.
    """
    x2d = _check_pose("x2d", x2d, 2)
    colors = bone_colors() if color is None else (color,) * len(skeleton.BONES)
    # One collection for the 16 bones: one artist to draw instead of 16.
    segments = np.stack([x2d[skeleton.BONE_PARENTS], x2d[skeleton.BONE_CHILDREN]], axis=1)
    ax.add_collection(
        LineCollection(segments, colors=colors, linestyles=linestyle, alpha=alpha, linewidths=2)
    )
    ax.scatter(*x2d.T, s=6, color=CENTER_COLOR if color is None else color, alpha=alpha)
    ax.set_aspect("equal", adjustable="datalim")
    if invert_y and not ax.yaxis_inverted():
        ax.invert_yaxis()


def plot_skeleton_3d(
    ax,
    y3d,
    *,
    color=None,
    linestyle="-",
    alpha=1.0,
    azim: float = DEFAULT_FRONT_AZIM,
    elev: float = VIEW_ELEV,
    center=None,
    radius: float | None = None,
) -> None:
    """Draw one 3D pose on a 3D axes (`fig.add_subplot(projection="3d")`), z up.

    Args:
      ax: a matplotlib 3D axes.
      y3d: (17, 3) world mm (z up).
      color, linestyle, alpha: as in `plot_skeleton_2d`.
      azim, elev: viewing direction in degrees (matplotlib's `view_init`).
      center: (3,) centre of the cubic box in mm; None: the centre of the pose's bounding box.
      radius: half-size of the box in mm; None fits the pose. Pass the same `center` and
        `radius` to overlaid poses so that both fit.
    """
    y3d = _check_pose("y3d", y3d, 3)
    colors = bone_colors() if color is None else (color,) * len(skeleton.BONES)
    segments = np.stack([y3d[skeleton.BONE_PARENTS], y3d[skeleton.BONE_CHILDREN]], axis=1)
    ax.add_collection3d(
        Line3DCollection(segments, colors=colors, linestyles=linestyle, alpha=alpha, linewidths=2)
    )
    center = (y3d.min(axis=0) + y3d.max(axis=0)) / 2.0 if center is None else np.asarray(center)
    if radius is None:
        radius = float(np.max(np.abs(y3d - center))) * 1.05 + 1.0
    # A cubic box keeps the aspect ratio true (matplotlib's 3D axes stretch each axis to fit).
    ax.set_xlim(center[0] - radius, center[0] + radius)
    ax.set_ylim(center[1] - radius, center[1] + radius)
    ax.set_zlim(center[2] - radius, center[2] + radius)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.view_init(elev=elev, azim=azim)
    # No ticks: millimetre ticks on a rotated 3D box are unreadable, and ticks dominate the
    # drawing time of a grid.
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_zticks([])


def front_azimuth(y3d, cam_center) -> float:
    """Azimuth (degrees) of the view from the camera towards the pose's root, about world z.

    `y3d` (17, 3) world mm, `cam_center` (3,) world mm (`Camera.center`). A 3D "front" view
    from this azimuth faces the subject the way the input image does.
    """
    d = np.asarray(cam_center, np.float64) - np.asarray(y3d, np.float64)[skeleton.ROOT]
    return math.degrees(math.atan2(d[1], d[0]))


def _save(fig: Figure, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=fig.dpi)
    return path


def lifted_grid_png(
    path,
    x2d,
    pred3d,
    gt3d=None,
    *,
    titles: Sequence[str] | None = None,
    azimuths: Sequence[float] | None = None,
) -> Path:
    """A grid of lifting results: per row the 2D input, the 3D front view, the 3D side view.

    Args:
      path: output PNG.
      x2d: (R, 17, 2) pixels, the 2D input of each row.
      pred3d: (R, 17, 3) world mm, the prediction (coloured by side).
      gt3d: optional (R, 17, 3) world mm, drawn dashed grey under the prediction. Both poses
        are drawn root-aligned (the prediction is moved onto the ground-truth root), as the
        metrics compare them.
      titles: optional R row labels (e.g. "worst 1: PA-MPJPE 212 mm").
      azimuths: optional R front-view azimuths in degrees (see `front_azimuth`); the side
        view is 90 degrees further.
    Returns:
      The path written.
    """
    x2d, pred3d = np.asarray(x2d), np.asarray(pred3d)
    rows = x2d.shape[0]
    if x2d.ndim != 3 or pred3d.shape != (rows, skeleton.NUM_JOINTS, 3):
        raise ValueError(
            f"x2d, pred3d: expected shapes (R, 17, 2), (R, 17, 3), got {x2d.shape}, {pred3d.shape}"
        )
    if gt3d is not None and np.shape(gt3d) != pred3d.shape:
        raise ValueError(f"gt3d: expected shape {pred3d.shape}, got {np.shape(gt3d)}")
    for name, seq in (("titles", titles), ("azimuths", azimuths)):
        if seq is not None and len(seq) != rows:
            raise ValueError(f"{name}: expected {rows} entries, got {len(seq)}")
    fig = Figure(figsize=(9.0, 3.0 * max(rows, 1)), dpi=80)
    for r in range(rows):
        pred = pred3d[r]
        gt = None if gt3d is None else np.asarray(gt3d[r])
        if gt is not None:
            pred = pred - pred[skeleton.ROOT] + gt[skeleton.ROOT]
        both = pred if gt is None else np.concatenate([pred, gt])
        center = (both.min(axis=0) + both.max(axis=0)) / 2.0
        radius = float(np.max(np.abs(both - center))) * 1.05 + 1.0
        ax = fig.add_subplot(rows, 3, 3 * r + 1)
        plot_skeleton_2d(ax, x2d[r])
        ax.set_title(titles[r] if titles is not None else "2D input", fontsize=9)
        azim = DEFAULT_FRONT_AZIM if azimuths is None else float(azimuths[r])
        for col, (view, az) in enumerate((("front", azim), ("side", azim + 90.0))):
            ax3 = fig.add_subplot(rows, 3, 3 * r + 2 + col, projection="3d")
            if gt is not None:
                plot_skeleton_3d(
                    ax3, gt, color=GT_COLOR, linestyle="--", azim=az, center=center, radius=radius
                )
            plot_skeleton_3d(ax3, pred, azim=az, center=center, radius=radius)
            ax3.set_title(f"3D {view}" + (" (grey: GT)" if gt is not None else ""), fontsize=9)
    # Fixed margins: tight_layout would draw the (slow) 3D axes once more to measure them.
    height = fig.get_figheight()
    fig.subplots_adjust(
        left=0.06, right=0.98, bottom=0.2 / height, top=1.0 - 0.3 / height, wspace=0.1, hspace=0.25
    )
    return _save(fig, path)


def per_joint_error_png(
    path,
    errors: Mapping[str, np.ndarray],
    *,
    joint_names: Sequence[str] = skeleton.JOINT_NAMES,
    title: str = "Per-joint error",
    ylabel: str = "error (mm)",
) -> Path:
    """Grouped bar chart of per-joint errors.

    Args:
      path: output PNG.
      errors: label -> (J,) mean error per joint in mm (e.g. {"MPJPE": ..., "PA-MPJPE": ...}).
      joint_names: J tick labels.
    """
    if not errors:
        raise ValueError("errors: expected at least one series, got none")
    num = len(joint_names)
    for label, e in errors.items():
        if np.shape(e) != (num,):
            raise ValueError(f"errors[{label!r}]: expected shape ({num},), got {np.shape(e)}")
    fig = Figure(figsize=(10.0, 4.0), dpi=80)
    ax = fig.add_subplot()
    width = 0.8 / len(errors)
    x = np.arange(num)
    for i, (label, e) in enumerate(errors.items()):
        ax.bar(x + (i - (len(errors) - 1) / 2) * width, np.asarray(e), width, label=label)
    ax.set_xticks(x)
    ax.set_xticklabels(joint_names, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def pck_curve_png(
    path,
    thresholds,
    curves: Mapping[str, np.ndarray],
    *,
    title: str = "PCK vs threshold",
    mark: float | None = None,
) -> Path:
    """Error-vs-threshold curves: PCK (%) against the threshold (mm).

    Args:
      path: output PNG.
      thresholds: (T,) mm.
      curves: label -> (T,) PCK in % (e.g. {"PCK": ..., "N-PCK": ...}); the legend shows the
        area under each curve (mean over the thresholds, the AUC of the protocol).
      mark: optional threshold to mark with a vertical line (150 mm for PCK@150).
    """
    thresholds = np.asarray(thresholds, np.float64)
    if thresholds.ndim != 1 or not curves:
        raise ValueError(
            f"thresholds, curves: expected (T,) and at least one curve, got {thresholds.shape} "
            f"and {len(curves)}"
        )
    fig = Figure(figsize=(5.0, 4.0), dpi=80)
    ax = fig.add_subplot()
    for label, curve in curves.items():
        curve = np.asarray(curve, np.float64)
        if curve.shape != thresholds.shape:
            raise ValueError(
                f"curves[{label!r}]: expected shape {thresholds.shape}, got {curve.shape}"
            )
        ax.plot(thresholds, curve, marker=".", label=f"{label} (AUC {curve.mean():.1f})")
    if mark is not None:
        ax.axvline(mark, color="0.5", lw=1, linestyle=":")
    ax.set_xlabel("threshold (mm)")
    ax.set_ylabel("PCK (%)")
    ax.set_ylim(0.0, 101.0)
    ax.set_title(title)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def flow_samples_png(path, sampled: np.ndarray, real: np.ndarray) -> None:
    """PNG of normalised 2D poses: sampled (top row) and real (bottom row), (n, 17, 2) each."""
    n = max(len(sampled), len(real))
    fig = Figure(figsize=(1.6 * n, 3.6))
    FigureCanvasAgg(fig)
    for row, (poses, title) in enumerate(((sampled, "sampled"), (real, "real"))):
        for i, pose in enumerate(poses):
            ax = fig.add_subplot(2, n, row * n + i + 1)
            plot_skeleton_2d(ax, pose)
            ax.set_aspect("equal", adjustable="box")  # fixed limits: the same scale everywhere
            ax.set_xlim(-2.5, 2.5)
            ax.set_ylim(2.5, -2.5)  # image coordinates: v grows downwards
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_ylabel(title)
    fig.suptitle("Glow 2D pose prior: samples (T = 1) vs real normalised poses")
    fig.savefig(path, dpi=80)


def crop_predictions_png(path, crops: np.ndarray, gt: np.ndarray, pred: np.ndarray) -> None:
    """PNG of crops with the ground-truth (white, dashed) and predicted 2D poses, crop px."""
    n = len(crops)
    cols = min(n, 8)
    rows = -(-n // cols)
    fig = Figure(figsize=(2.0 * cols, 2.1 * rows))
    FigureCanvasAgg(fig)
    size = crops.shape[1]
    for i in range(n):
        ax = fig.add_subplot(rows, cols, i + 1)
        ax.imshow(crops[i], extent=(0, size, size, 0))
        plot_skeleton_2d(ax, gt[i], color="white", linestyle="--", alpha=0.8)
        plot_skeleton_2d(ax, pred[i])
        ax.set_aspect("equal", adjustable="box")  # the crop's frame, not the poses' limits
        ax.set_xlim(0, size)
        ax.set_ylim(size, 0)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("RegNet: predicted 2D (coloured) vs ground truth (white dashed)")
    fig.savefig(path, dpi=80)


def trajectory_png(path, root_xy, valid, error_px, fps: float, camera_xy=None, jumps=None) -> Path:
    """A video's summary: the root's path on the floor seen from above, and the 2D
    reprojection error per frame.

    Args:
      path: the PNG to write.
      root_xy: (T, 2) mm, the root (pelvis) on the floor (world x, y; z up).
      valid: (T,) bool, frames with a pose (the others are gaps in both panels).
      error_px: (T,) px, each frame's mean distance between the pose's projection and the
        detected keypoints (NaN where not known).
      fps: frames per second (the error's time axis in s).
      camera_xy: (2,) mm, the camera's position on the floor, drawn as a triangle.
      jumps: (T,) bool, frames whose keypoints jumped from the frame before (a cut, a switch
        of people: `video_refine.keypoint_jumps`), drawn as dashed lines over the error and
        crosses on the path; None: none.
    """
    root = np.asarray(root_xy, np.float64)
    valid = np.asarray(valid, bool)
    err = np.asarray(error_px, np.float64)
    T = len(valid)
    if root.shape != (T, 2) or err.shape != (T,):
        raise ValueError(
            f"root_xy, error_px: expected shapes ({T}, 2) and ({T},) for {T} frames, got "
            f"{root.shape} and {err.shape}"
        )
    if jumps is not None and np.shape(jumps) != (T,):
        raise ValueError(f"jumps: expected shape ({T},) for {T} frames, got {np.shape(jumps)}")
    fig = Figure(figsize=(10, 4.2), dpi=90)
    FigureCanvasAgg(fig)
    top, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    path_m = np.where(valid[:, None], root, np.nan) / 1000.0
    top.plot(path_m[:, 0], path_m[:, 1], color="0.6", linewidth=1.0, zorder=1)
    t = np.arange(T) / float(fps)
    # At most ~1,000 time-coloured dots (every k-th valid frame): a 10,000-frame clip's
    # scatter took most of the figure's second.
    shown = np.flatnonzero(valid)[:: max(1, int(valid.sum()) // 1000)]
    dots = top.scatter(path_m[shown, 0], path_m[shown, 1], c=t[shown], s=6, cmap="viridis",
                       zorder=2)  # fmt: skip
    fig.colorbar(dots, ax=top, label="time (s)")
    if camera_xy is not None:
        cx, cy = np.asarray(camera_xy, np.float64) / 1000.0
        top.scatter([cx], [cy], marker="^", s=60, color="k", label="camera", zorder=3)
        top.legend(loc="best", fontsize=8)
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title("root on the floor, seen from above")
    top.grid(alpha=0.3)
    right.plot(t, np.where(valid, err, np.nan), linewidth=1.0)
    cuts = np.flatnonzero(np.asarray(jumps, bool) & valid) if jumps is not None else []
    for i, k in enumerate(cuts):
        right.axvline(t[k], color=JUMP_COLOR, linestyle="--", linewidth=0.8,
                      label="keypoints jumped" if i == 0 else None)  # fmt: skip
    if len(cuts):
        top.scatter(path_m[cuts, 0], path_m[cuts, 1], marker="x", s=40, color=JUMP_COLOR,
                    label="keypoints jumped", zorder=3)  # fmt: skip
        top.legend(loc="best", fontsize=8)
        right.legend(loc="best", fontsize=8)
    right.set_xlabel("time (s)")
    right.set_ylabel("mean 2D reprojection error (px)")
    right.set_ylim(bottom=0.0)
    right.set_title("reprojection error per frame")
    right.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)
