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
