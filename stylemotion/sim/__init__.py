"""MuJoCo: scenes from the robot models, offscreen rendering, and the physics check.

* ``scene(robot, fixed_base=False) -> mujoco.MjModel`` and ``qpos_from_motion``
  (stylemotion.sim.scene).
* ``Renderer``, ``render_still``, ``render_video`` (stylemotion.sim.render; importing
  it chooses a headless GL back-end if MUJOCO_GL is unset).
* ``rollout(motion, robot, feedforward=False) -> RolloutReport`` (stylemotion.sim.rollout).
* ``zmp_from_motion(motion, robot)``: the planned ZMP (stylemotion.balance).
* ``probes``: stand / sway / lean motions that check the simulator itself.

The renderer is imported lazily so that physics-only users never touch OpenGL.
"""
from stylemotion.sim.gl import ensure_gl_backend

ensure_gl_backend()   # before the first import of mujoco below

from stylemotion.sim.rollout import RolloutReport, rollout  # noqa: E402
from stylemotion.sim.scene import qpos_from_motion, qpos_order, scene, scene_info  # noqa: E402
from stylemotion.balance import zmp_from_motion  # noqa: E402

__all__ = ["scene", "scene_info", "qpos_from_motion", "qpos_order", "rollout",
           "RolloutReport", "zmp_from_motion", "Renderer", "render_still", "render_video"]


def __getattr__(name):
    if name in ("Renderer", "render_still", "render_video"):
        from stylemotion.sim import render
        return getattr(render, name)
    raise AttributeError(name)
