"""The planned torques of the joints above the legs, in generate's report.

Not a bound the planner holds: a figure, so that a robotics engineer sees where the plan
asks a motor for more than its URDF effort limit (TALOS's shoulders, 22.3 N m, on the
sample's arm swings). Figures asserted: the inverse dynamics against pinocchio's own
with exact derivatives, the joints counted, and the report's ratios against MuJoCo's
inverse dynamics of the same CSV (the physics check's feed-forward).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from stylemotion import pipeline
from stylemotion.motion import RobotMotion
from stylemotion.robot import load_robot
from stylemotion.temporal import effort

PROJECT = "projects/folk_dance.smproj"


@pytest.fixture(scope="module")
def talos():
    return load_robot("talos")


def test_only_joints_whose_subtree_carries_no_foot_are_counted(talos):
    names = [talos.joint_names[c] for c in effort.contact_free_columns(talos)]
    assert not [n for n in names if n.startswith("leg_")]
    assert {"torso_1_joint", "arm_left_2_joint", "arm_right_7_joint", "head_2_joint"} <= set(names)
    assert len(names) == talos.n_joints - 12


def test_planned_torques_are_the_inverse_dynamics_of_the_motion(talos):
    # a shoulder swinging and the base moving up and down, known in closed form
    rate, n = 240.0, 240
    t = np.arange(n) / rate
    q = np.tile(talos.default_q, (n, 1))
    j = talos.joint_names.index("arm_left_2_joint")
    w = 2 * np.pi * 1.5
    q[:, j] += 0.3 * np.sin(w * t)
    base = np.column_stack([np.zeros(n), np.zeros(n), 1.0 + 0.05 * np.sin(w * t)])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    motion = RobotMotion(rate_hz=rate, base_pos=base, base_quat=quat,
                         joint_names=talos.joint_names, q=q)
    cols = effort.contact_free_columns(talos)
    tau = effort.planned_torques(talos, motion, cols)
    data = talos.model.createData()
    for k in (30, 120, 200):
        v = np.zeros(talos.model.nv)
        a = np.zeros(talos.model.nv)
        v[2], a[2] = 0.05 * w * np.cos(w * t[k]), -0.05 * w * w * np.sin(w * t[k])
        v[6 + j], a[6 + j] = 0.3 * w * np.cos(w * t[k]), -0.3 * w * w * np.sin(w * t[k])
        exact = pin.rnea(talos.model, data, talos.configuration(base[k], quat[k], q[k]), v,
                         a)[6 + np.asarray(cols)]
        assert np.abs(tau[k] - exact).max() < 0.01 * np.abs(exact).max() + 1e-3


def _mujoco_ratio(motion, robot) -> dict:
    from stylemotion.sim.rollout import _feedforward, _plan_derivatives
    from stylemotion.sim.scene import qpos_from_motion, scene, scene_info
    model = scene(robot)
    info = scene_info(model)
    effort_nm = model.jnt_actfrcrange[model.actuator_trnid[info.servo_actuators, 0], 1]
    plan = qpos_from_motion(model, motion)
    qv, qa = _plan_derivatives(model, plan, motion.dt)
    tau = _feedforward(model, info, plan, qv, qa)
    ratio = np.abs(tau) / np.where(effort_nm > 0, effort_nm, np.inf)
    return dict(zip(info.joint_names, ratio.max(axis=0)))


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_the_report_gives_the_torques_mujoco_finds(name):
    gen = pipeline.generate(pipeline.project_from_input(PROJECT, robot=name), tempo=1.0,
                            robot=name)
    report = gen.report
    over = report["upper_torque_over_limit"]
    assert [o["ratio"] for o in over] == sorted((o["ratio"] for o in over), reverse=True)
    mujoco = _mujoco_ratio(gen.motion, gen.robot)
    if name == "talos":
        # the shoulder's abduction: 2.1x its 22.3 N m on the sample's swings
        assert report["max_upper_torque_ratio"] > 1.5 and over[0]["joint"] == "arm_left_2_joint"
        for o in over[:3]:
            assert o["ratio"] == pytest.approx(mujoco[o["joint"]], rel=0.12), o
    else:
        # G1's arms are strong for their weight: every joint above the legs within its limit
        assert report["max_upper_torque_ratio"] < 1.0 and over == []
        cols = effort.contact_free_columns(gen.robot)
        worst = max(mujoco[gen.robot.joint_names[c]] for c in cols)
        assert report["max_upper_torque_ratio"] == pytest.approx(worst, rel=0.15)
