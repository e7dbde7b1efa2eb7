"""Skeleton plots and evaluation figures: bones, side colours, views, PNG files."""

import matplotlib.colors as mcolors
import matplotlib.image as plt_image
import numpy as np
import pytest
from matplotlib.figure import Figure

from epoch_jax.drawing import viz
from epoch_jax.geometry import camera, skeleton

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _pose3d(seed=0):
    rng = np.random.default_rng(seed)
    pose = rng.normal(0.0, 300.0, (skeleton.NUM_JOINTS, 3))
    pose[:, 2] += 1000.0
    return pose


def test_bone_colors_follow_the_skeleton_sides():
    colors = viz.bone_colors()
    assert len(colors) == len(skeleton.BONES)
    for (child, _), color in zip(skeleton.BONES, colors, strict=True):
        if child in skeleton.JOINTS_LEFT:
            assert color == viz.LEFT_COLOR
        elif child in skeleton.JOINTS_RIGHT:
            assert color == viz.RIGHT_COLOR
        else:
            assert color == viz.CENTER_COLOR
    assert viz.LEFT_COLOR != viz.RIGHT_COLOR


def test_plot_skeleton_2d_draws_every_bone_in_image_coordinates():
    x2d = _pose3d()[:, :2]
    ax = Figure().add_subplot()
    viz.plot_skeleton_2d(ax, x2d)
    (bones,) = ax.collections[:1]
    segments = np.array(bones.get_segments())
    expected = np.stack([x2d[skeleton.BONE_PARENTS], x2d[skeleton.BONE_CHILDREN]], axis=1)
    np.testing.assert_allclose(segments, expected)
    left = next(i for i, (c, _) in enumerate(skeleton.BONES) if c in skeleton.JOINTS_LEFT)
    np.testing.assert_allclose(bones.get_colors()[left], mcolors.to_rgba(viz.LEFT_COLOR))
    assert ax.yaxis_inverted()  # v grows downwards, as in the image


def test_plot_skeleton_3d_uses_a_cubic_box_containing_the_pose():
    pose = _pose3d()
    ax = Figure().add_subplot(projection="3d")
    viz.plot_skeleton_3d(ax, pose, azim=30.0)
    lims = np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()])
    sizes = np.diff(lims, axis=1)[:, 0]
    np.testing.assert_allclose(sizes, sizes[0])  # a cube
    assert np.all(lims[:, 0] <= pose.min(0)) and np.all(lims[:, 1] >= pose.max(0))
    assert ax.azim == pytest.approx(30.0)
    with pytest.raises(ValueError, match=r"y3d.*\(17, 3\)"):
        viz.plot_skeleton_3d(ax, pose[:16])


def test_front_azimuth_looks_from_the_camera():
    pose = _pose3d()
    pose -= pose[skeleton.ROOT]
    # Camera 4 m along -y of the root: matplotlib's azimuth -90 views from -y.
    cam = camera.Camera(
        np.array([1000.0, 1000.0]),
        np.array([500.0, 500.0]),
        camera.GAMMA_FROM_WORLD,
        np.array([0.0, 0.0, 4000.0]),
    )
    np.testing.assert_allclose(np.asarray(cam.center), [0.0, -4000.0, 0.0], atol=1e-3)
    assert viz.front_azimuth(pose, np.asarray(cam.center)) == pytest.approx(-90.0)
    assert viz.front_azimuth(pose, [1000.0, 0.0, 0.0]) == pytest.approx(0.0)


def test_figures_are_written_as_png(tmp_path):
    rng = np.random.default_rng(1)
    gt = np.stack([_pose3d(1), _pose3d(2)])
    pred = gt + rng.normal(0.0, 20.0, gt.shape)
    x2d = gt[..., :2]
    grid = viz.lifted_grid_png(
        tmp_path / "sub" / "grid.png", x2d, pred, gt, titles=["a", "b"], azimuths=[0.0, 45.0]
    )
    curve = viz.pck_curve_png(
        tmp_path / "pck.png", np.arange(0, 151, 5), {"PCK": np.linspace(0, 100, 31)}, mark=150.0
    )
    bars = viz.per_joint_error_png(
        tmp_path / "bars.png", {"MPJPE": np.arange(17.0), "PA-MPJPE": np.ones(17)}
    )
    for path in (grid, curve, bars):
        assert path.read_bytes()[:8] == PNG_MAGIC, path
    # Without ground truth the grid still has one row per pose.
    viz.lifted_grid_png(tmp_path / "pred_only.png", x2d[:1], pred[:1])
    assert (tmp_path / "pred_only.png").read_bytes()[:8] == PNG_MAGIC


def test_figure_inputs_are_checked(tmp_path):
    gt = np.stack([_pose3d(1), _pose3d(2)])
    with pytest.raises(ValueError, match="gt3d"):
        viz.lifted_grid_png(tmp_path / "x.png", gt[..., :2], gt, gt[:1])
    with pytest.raises(ValueError, match="titles"):
        viz.lifted_grid_png(tmp_path / "x.png", gt[..., :2], gt, titles=["one"])
    with pytest.raises(ValueError, match="errors"):
        viz.per_joint_error_png(tmp_path / "x.png", {"MPJPE": np.ones(16)})
    with pytest.raises(ValueError, match="curves"):
        viz.pck_curve_png(tmp_path / "x.png", np.arange(3.0), {"PCK": np.ones(4)})
    assert not (tmp_path / "x.png").exists()


def test_the_video_summary_marks_the_jumps_of_the_keypoints(tmp_path):
    """Frames whose keypoints jumped (a cut) are dashed lines over the error and crosses on
    the path, in `JUMP_COLOR`, which nothing else in the figure uses."""
    T = 200
    t = np.arange(T)
    root = np.stack([np.cos(t / 30.0), 4.0 + np.sin(t / 30.0)], -1) * 1000.0
    valid, err = np.ones(T, bool), 1.0 + np.sin(t / 5.0) ** 2
    jumps = np.zeros(T, bool)
    jumps[[60, 140]] = True
    rgb = np.asarray(mcolors.to_rgb(viz.JUMP_COLOR)) * 255.0

    def marked(jumps):
        path = viz.trajectory_png(tmp_path / "t.png", root, valid, err, 20.0, (0.0, 0.0), jumps)
        image = plt_image.imread(str(path))[..., :3] * 255.0
        return int((np.abs(image - rgb).max(-1) < 40).sum())

    assert marked(None) == 0 and marked(np.zeros(T, bool)) == 0
    assert marked(jumps) > 200  # two dashed lines the plot's height, two crosses
    with pytest.raises(ValueError, match="jumps"):
        viz.trajectory_png(tmp_path / "t.png", root, valid, err, 20.0, None, jumps[:-1])
