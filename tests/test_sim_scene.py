"""MuJoCo scene: built from robot.toml + URDF, holds its default posture standing."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from stylemotion.errors import StylemotionError
from stylemotion.motion import RobotMotion
from stylemotion.robot import load_robot
from stylemotion.sim import qpos_from_motion, qpos_order, scene, scene_info


@pytest.fixture(scope="module", params=["talos", "g1"])
def robot(request):
    return load_robot(request.param)


@pytest.fixture(scope="module")
def model(robot):
    return scene(robot)


def test_scene_has_actuated_joints_cameras_floor_and_meshes(robot, model):
    info = scene_info(model)
    servos = [model.actuator(int(a)).name for a in info.servo_actuators]
    assert set(servos) == set(robot.joint_names) == set(info.joint_names)
    # Each servo drives the joint of its own name; each joint also has a torque motor
    # for the feed-forward, and an effort limit clamping both.
    for servo, motor in zip(info.servo_actuators, info.feedforward_actuators):
        joint = int(model.actuator_trnid[servo, 0])
        assert model.joint(joint).name == model.actuator(int(servo)).name
        assert model.actuator_trnid[motor, 0] == joint
        assert model.actuator_gainprm[servo, 0] > 0 and model.actuator_biasprm[servo, 1] < 0
        assert model.jnt_actfrclimited[joint] and model.jnt_actfrcrange[joint, 1] > 0
        assert model.dof_armature[model.jnt_dofadr[joint]] > 0
    assert model.nu == 2 * len(robot.joint_names)
    assert model.nq == 7 + len(robot.joint_names)
    assert {model.camera(i).name for i in range(model.ncam)} >= {"track", "front"}
    assert model.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE
    assert model.ntex >= 1 and model.nlight >= 1
    # Visual meshes resolved from the installed package (not discarded).
    visual = (model.geom_group == 1) & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert visual.sum() >= 20


def test_default_keyframe_puts_the_lowest_sole_point_on_the_floor(robot, model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("default").id)
    mujoco.mj_kinematics(model, data)
    from stylemotion.sim.scene import lowest_sole_point
    assert abs(lowest_sole_point(model, data)) < 1e-9
    # Same standing height as the robot model's own (pinocchio) figure.
    assert scene_info(model).nominal_base_height == pytest.approx(robot.standing_base_height,
                                                                  abs=1e-6)


def test_default_posture_held_for_3_s_stays_upright(robot, model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("default").id)
    info = scene_info(model)
    start = data.qpos.copy()
    mujoco.mj_step(model, data, nstep=int(3.0 / model.opt.timestep))
    assert data.qpos[2] > 0.98 * start[2]
    tilt = 2 * np.arccos(min(1.0, abs(data.qpos[3])))
    assert tilt < 0.02
    assert np.max(np.abs(data.qpos[info.qpos_adr] - start[info.qpos_adr])) < 0.02
    # Only the soles touch the floor.
    floor = info.floor_geom
    touching = {int(g) for c in range(data.ncon) for g in data.contact.geom[c] if g != floor}
    assert touching and touching <= set(info.sole_geoms.values())


def test_fixed_base_variant_compiles_and_holds_the_base(robot):
    model = scene(robot, fixed_base=True)
    assert model.nq == len(robot.joint_names)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("default").id)
    mujoco.mj_step(model, data, nstep=250)
    info = scene_info(model)
    assert info.fixed_base
    assert data.xpos[info.root_body][2] == pytest.approx(robot.standing_base_height, abs=1e-6)


def test_qpos_from_motion_maps_base_and_joints_by_name(robot, model):
    rng = np.random.default_rng(3)
    n = 4
    q = robot.default_q + rng.uniform(-0.1, 0.1, (n, len(robot.joint_names)))
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    pos = rng.normal(size=(n, 3))
    # Columns in reverse order: the mapping is by name, not by position.
    motion = RobotMotion(120.0, pos, quat, robot.joint_names[::-1], q[:, ::-1])
    qpos = qpos_from_motion(model, motion)
    assert qpos.shape == (n, model.nq)
    np.testing.assert_allclose(qpos[:, :3], pos)
    np.testing.assert_allclose(qpos[:, 3:7], quat)
    order = qpos_order(model)
    for col, name in enumerate(robot.joint_names):
        np.testing.assert_allclose(qpos[:, order.index(name)], q[:, col])
    # The mapping agrees with pinocchio on where the chest is.
    data = mujoco.MjData(model)
    data.qpos[:] = qpos[0]
    mujoco.mj_kinematics(model, data)
    link = robot.frames["chest"]          # a moving link on both robots
    pos_pin, _ = robot.frame_pose(robot.configuration(pos[0], quat[0], q[0]), link)
    np.testing.assert_allclose(data.xpos[model.body(link).id], pos_pin, atol=1e-6)


def test_qpos_from_motion_rejects_joints_of_another_robot(model):
    motion = RobotMotion(120.0, np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)),
                         ("no_such_joint",), np.zeros((2, 1)))
    with pytest.raises(StylemotionError, match="no_such_joint"):
        qpos_from_motion(model, motion)


def _servo_figures(model):
    """(name, effort, kp, armature) of every position servo."""
    info = scene_info(model)
    out = []
    for servo in info.servo_actuators:
        joint = int(model.actuator_trnid[servo, 0])
        out.append((model.joint(joint).name, float(model.jnt_actfrcrange[joint, 1]),
                    float(model.actuator_gainprm[servo, 0]),
                    float(model.dof_armature[model.jnt_dofadr[joint]])))
    return out


def test_servo_gains_and_armature_follow_robot_toml_sim(robot, model):
    from stylemotion.sim.scene import _ARMATURE_PER_NM, _FULL_EFFORT_ERROR_RAD
    sim = robot.config.get("sim", {})
    error = sim.get("servo_full_effort_error_rad", _FULL_EFFORT_ERROR_RAD)
    per_nm = sim.get("armature_per_nm", _ARMATURE_PER_NM)
    for name, effort, kp, armature in _servo_figures(model):
        assert kp == pytest.approx(effort / error, rel=1e-9), name
        assert armature == pytest.approx(per_nm * effort, rel=1e-9), name
        # Every robot keeps a servo frequency the 2 ms step integrates safely.
        assert 150.0 < np.sqrt(kp / armature) < 300.0, name
    if robot.name == "g1":
        # G1's own actuators: knee (7520-22, 139 N m) ~0.028 kg m^2, full torque at 0.1 rad.
        figures = {name: (kp, armature) for name, _, kp, armature in _servo_figures(model)}
        kp, armature = figures["left_knee_joint"]
        assert kp == pytest.approx(1390.0) and armature == pytest.approx(0.0278)


def test_a_bad_sim_setting_is_a_user_error():
    robot = load_robot("g1", {"sim": {"servo_full_effort_error_rad": -0.1}})
    with pytest.raises(StylemotionError, match="servo_full_effort_error_rad"):
        scene(robot)


def test_mujoco_and_pinocchio_models_agree_body_by_body(robot, model):
    """Mass, centre of mass and inertia of every moving body, world frame, at a
    random posture: the physics check and the planner simulate the same robot."""
    import pinocchio as pin
    rng = np.random.default_rng(3)
    q = np.clip(robot.default_q + rng.uniform(-0.4, 0.4, len(robot.default_q)),
                robot.lower, robot.upper)
    base, quat = np.array([0.1, -0.2, 0.9]), np.array([0.96, 0.1, -0.2, 0.17])
    quat /= np.linalg.norm(quat)
    qfull = robot.configuration(base, quat, q)
    pin.forwardKinematics(robot.model, robot.data, qfull)
    data = mujoco.MjData(model)
    names = qpos_order(model)
    data.qpos[:7] = np.r_[base, quat]
    for name, value in zip(robot.joint_names, q):
        data.qpos[names.index(name)] = value
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    assert model.nbody - 1 == robot.model.njoints - 1       # world + one body per joint
    checked = 0
    for j in range(1, robot.model.njoints):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, robot.model.names[j])
        body = int(model.jnt_bodyid[jid]) if jid >= 0 else scene_info(model).root_body
        inertia, placement = robot.model.inertias[j], robot.data.oMi[j]
        assert model.body_mass[body] == pytest.approx(inertia.mass, rel=1e-9)
        assert np.allclose(data.xipos[body], placement.act(inertia.lever), atol=1e-9)
        rot = data.ximat[body].reshape(3, 3)
        world_mj = rot @ np.diag(model.body_inertia[body]) @ rot.T
        world_pin = placement.rotation @ inertia.inertia @ placement.rotation.T
        assert np.allclose(world_mj, world_pin, atol=1e-6 * max(1.0, np.trace(world_pin)))
        checked += 1
    assert checked == robot.model.njoints - 1
    assert np.allclose(data.subtree_com[scene_info(model).root_body],
                       pin.centerOfMass(robot.model, robot.data, qfull), atol=1e-9)
