"""Offscreen rendering: the robot shows, postures differ, files are written (headless)."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion.export import write_csv
from stylemotion.robot import load_robot
from stylemotion.sim import probes, scene
from stylemotion.sim.render import Renderer, parse_size, render_still, render_video, support_polygon
from stylemotion.errors import StylemotionError


@pytest.fixture(scope="module")
def talos():
    return load_robot("talos")


@pytest.fixture(scope="module")
def renderer(talos):
    with Renderer(scene(talos), 640, 480) as r:
        yield r


def changed_fraction(a: np.ndarray, b: np.ndarray) -> float:
    return float((np.abs(a.astype(int) - b.astype(int)).sum(axis=-1) > 30).mean())


def test_default_posture_still_shows_the_robot(renderer):
    renderer.show_robot = True
    robot_image = renderer.frame(renderer.model.key_qpos[0])
    renderer.show_robot = False
    empty = renderer.frame(renderer.model.key_qpos[0])
    renderer.show_robot = True
    assert robot_image.shape == (480, 640, 3) and robot_image.dtype == np.uint8
    assert changed_fraction(robot_image, empty) > 0.05
    # The empty scene is not blank: floor grid and sky have several shades.
    assert len(np.unique(empty.reshape(-1, 3), axis=0)) > 20


def test_two_postures_give_clearly_different_images(renderer):
    qpos = renderer.model.key_qpos[0].copy()
    a = renderer.frame(qpos)
    raised = qpos.copy()            # both arms out to the sides
    raised[renderer.model.joint("arm_left_2_joint").qposadr[0]] = 1.4
    raised[renderer.model.joint("arm_right_2_joint").qposadr[0]] = -1.4
    b = renderer.frame(raised)
    assert changed_fraction(a, b) > 0.05
    # Same posture twice renders the same image (the change is the posture's).
    assert changed_fraction(a, renderer.frame(qpos)) == 0.0


def _visual_faces(model) -> int:
    import mujoco
    mesh = (model.geom_group == 1) & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    return int(model.mesh_facenum[model.geom_dataid[mesh]].sum())


def test_decimated_visual_meshes_look_like_the_original_meshes(talos, renderer):
    """The preview's visual meshes (quadric-decimated) keep about half the faces of
    the 4 mm-clustered meshes, and the image stays within a few pixels of the one
    drawn with the CAD meshes as they come."""
    pytest.importorskip("fast_simplification")
    clustered = scene(talos, visual_face_fraction=0.0)
    assert _visual_faces(renderer.model) < 0.65 * _visual_faces(clustered)
    qpos = renderer.model.key_qpos[0]
    with Renderer(scene(talos, mesh_cell_m=0.0), 640, 480) as original:
        reference = original.frame(qpos)
    decimated = renderer.frame(qpos)
    renderer.show_robot = False
    robot_pixels = changed_fraction(decimated, renderer.frame(qpos))
    renderer.show_robot = True
    # Fewer pixels change than with the clustered meshes it replaces, and only a
    # small share of the robot's own pixels (edges moved by about a pixel).
    with Renderer(clustered, 640, 480) as before:
        clustered_change = changed_fraction(before.frame(qpos), reference)
    change = changed_fraction(decimated, reference)
    assert change < clustered_change
    assert change < 0.15 * robot_pixels


def test_render_meshes_leave_the_physics_unchanged(talos):
    """Visual decimation touches no collision mesh, mass or inertia: a short
    simulation is bitwise the same as with the visual meshes clustered."""
    import mujoco

    models = [scene(talos), scene(talos, visual_face_fraction=0.0)]
    final = []
    for model in models:
        collision = model.geom_group != 1
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, model.key("default").id)
        data.qpos[7 + 3] += 0.2            # a joint off its target: the servo acts
        mujoco.mj_step(model, data, nstep=250)
        final.append((data.qpos.copy(), model.body_mass.copy(), model.body_inertia.copy(),
                      model.geom_size[collision].copy(), model.geom_aabb[collision].copy()))
    for a, b in zip(*final):
        assert np.array_equal(a, b)
    # Meshes of collision geoms are the clustered ones in both.
    for model in models:
        mesh_geoms = (model.geom_group != 1) & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
        assert not any(model.mesh(int(m)).name.endswith(":visual")
                       for m in model.geom_dataid[mesh_geoms])


def test_offscreen_buffer_is_the_image_size(renderer):
    # The framebuffer is allocated at the render size (cheaper to clear per frame);
    # the model's own maximum is left as it was.
    assert renderer._renderer._mjr_context.offWidth == 640
    assert renderer._renderer._mjr_context.offHeight == 480
    assert renderer.model.vis.global_.offwidth == 1920


def test_overlays_draw_zmp_and_support_polygon(renderer):
    qpos = renderer.model.key_qpos[0]
    plain = renderer.frame(qpos)
    marked = renderer.frame(qpos, zmp=np.array([0.25, 0.0]), support=True)
    diff = np.abs(marked.astype(int) - plain.astype(int)).sum(-1) > 30
    assert diff.mean() > 0.0005
    # The polygon spans both soles: wider than one foot, about the stance width.
    polygon = support_polygon(renderer.model, renderer.data)
    assert len(polygon) >= 4
    assert np.ptp(polygon[:, 1]) > 0.2


def test_still_and_video_files(tmp_path, talos):
    import imageio.v3 as iio

    motion = probes.sway(talos, duration_s=0.5)
    png = render_still(motion, talos, tmp_path / "still.png", 0.25, size=(320, 240))
    image = iio.imread(png)
    assert image.shape == (240, 320, 3)
    gif = render_video(motion, talos, tmp_path / "clip.gif", fps=10, size=(160, 120))
    assert iio.imread(gif, index=None).shape[0] == 6
    mp4 = render_video(motion, talos, tmp_path / "clip.mp4", fps=20, size=(320, 240),
                       show_zmp=True, show_support=True)
    import imageio.v2 as imageio
    with imageio.get_reader(mp4) as reader:
        assert reader.count_frames() == 11
        assert reader.get_data(0).shape == (240, 320, 3)


def test_render_cli_writes_a_png(tmp_path, talos):
    import imageio.v3 as iio

    from stylemotion.cli import main

    motion = probes.stand(talos, duration_s=0.2)
    csv = write_csv(motion, tmp_path / "stand.csv")
    out = tmp_path / "out.png"
    assert main(["render", str(csv), "--robot", "talos", "--time", "0.1", "-o", str(out),
                 "--size", "320x240"]) == 0
    assert iio.imread(out).shape == (240, 320, 3)
    assert main(["render", str(csv), "--robot", "talos", "--time", "9", "-o", str(out)]) == 2


def test_size_parsing():
    assert parse_size("640x480") == (640, 480)
    for bad in ("640", "axb", "5000x5000"):
        with pytest.raises(StylemotionError):
            parse_size(bad)
