"""MuJoCo scene of a robot, built through ``mujoco.MjSpec`` from its robot.toml and URDF.

The scene is what the preview renders and what the physics check simulates:
floor plane with a grid texture, lights, a tracking and a fixed front camera, a
free-floating (or fixed) base, position servos on every actuated joint named as the
URDF joints, and contacts between the robot and the floor.

Contacts. Each foot touches the floor through one thin box whose bottom face is the
sole rectangle of robot.toml ([sole], in the sole frame of [frames] left_foot /
right_foot): the sole is then exactly the support area the balance module reasons
about, and the measured centre of pressure is comparable with the planned ZMP. The
foot's own collision meshes are switched off. All other collision geoms touch only
the floor (a touch means a fall), except the lower legs, which collide left against
right (the one self-contact a dance can actually cause).

Geom groups: 0 floor and decoration, 1 robot visuals, 3 collision geoms (hidden).
Meshes: collision meshes are vertex-clustered on a 4 mm grid; visual meshes are
quadric-decimated copies of their own (see _simplify_meshes), so what the preview
draws never changes what the physics touches.
Keyframe "default": the robot.toml default posture with the lowest foot point
exactly at z = 0, ctrl = that posture.
"""
from __future__ import annotations

import copy
import functools
import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.motion import RobotMotion

ROOT_JOINT = "root"
SOLE_GEOMS = {"left": "left_sole", "right": "right_sole"}
SOLE_THICKNESS_M = 0.01
FLOOR_SIZE_M = 20.0
MAX_RENDER_SIZE = (1920, 1080)
TIMESTEP_S = 0.002
MESH_CELL_M = 0.004       # mesh simplification grid (see _simplify_meshes)
VISUAL_FACE_FRACTION = 0.5   # visual meshes keep this share of the 4 mm grid's faces
VISUAL_MESH_SUFFIX = ":visual"   # a mesh's visual-only copy (when collision uses it too)
DECIMATE_AGG = 2.0   # fast-simplification aggressiveness; its default 7 turns G1's fingers to spikes

# Contact bits: (contype & other.conaffinity) or (other.contype & conaffinity).
_FLOOR_BIT, _ROBOT_BIT, _LEFT_BIT, _RIGHT_BIT = 1, 2, 4, 8

# Servos per joint, from the URDF effort limit e (MuJoCo's URDF import keeps it as the
# joint's actuatorfrcrange, which clamps the total actuator torque): kp = e / 7.5 mrad
# (full torque at 7.5 mrad error: TALOS knee 4e4 N m/rad), armature = 3.02e-3 s^2 * e
# (reflected rotor inertia), so every servo has the same natural frequency
# sqrt(kp / armature) ~ 210 rad/s, safe at the 2 ms step; critically damped (MuJoCo's
# dampratio, on each joint's inertia at qpos0). A robot.toml [sim] section may set
# servo_full_effort_error_rad and armature_per_nm for its own actuators (see
# robots/g1/robot.toml: G1's stiff-servo legs rock its narrow soles onto their edges).
_FULL_EFFORT_ERROR_RAD = 0.0075
_ARMATURE_PER_NM = 0.00302
_DAMPING_OVER_KP = 0.002    # passive joint damping
_FALLBACK_EFFORT_PER_KG = 1.5   # N m per robot kg for a joint without an effort limit
FEEDFORWARD_SUFFIX = ":ff"      # motor actuators carrying the feed-forward torque


@dataclass(frozen=True)
class SceneInfo:
    """Names and indices the renderer and the rollout need (read from the model)."""
    root_body: int
    fixed_base: bool
    foot_bodies: dict          # side -> body id
    sole_geoms: dict           # side -> geom id
    floor_geom: int
    joint_names: tuple         # actuated joints, in servo actuator order (0 .. N-1)
    qpos_adr: np.ndarray       # qpos address of each actuated joint
    dof_adr: np.ndarray        # dof address of each actuated joint
    servo_actuators: np.ndarray        # actuator id of each joint's position servo
    feedforward_actuators: np.ndarray  # actuator id of each joint's feed-forward motor
    nominal_base_height: float


def robot_data_dir() -> Path:
    """example-robot-data's robots folder (via the robot package when available)."""
    try:
        from stylemotion.robot import robot_data_dir as from_robot
        return Path(from_robot())
    except ImportError:  # the robot package not installed yet: same lookup
        import importlib.metadata
        return Path(importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data/robots"))


def _urdf_text(robot) -> str:
    """The URDF with package:// mesh paths made absolute and visuals kept.

    MuJoCo's URDF reader strips nothing useful from package:// URIs (it would look
    for a file literally named so), so every package://example-robot-data/robots/
    prefix becomes the installed robots folder."""
    path = Path(robot.urdf_path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise StylemotionError(f"cannot read the robot's URDF: {error}", path=path) from error
    data_dir = robot_data_dir()
    text = text.replace("package://example-robot-data/robots/", f"{data_dir}/")
    # Any other package://<name>/ is resolved against the share folder.
    text = re.sub(r"package://([^/\"']+)/", lambda m: f"{data_dir.parent.parent}/{m.group(1)}/", text)
    compiler = ('<mujoco><compiler discardvisual="false" strippath="false" '
                'fusestatic="true" balanceinertia="true"/></mujoco>')
    text, count = re.subn(r"(<robot\b[^>]*>)", lambda m: m.group(1) + compiler, text, count=1)
    if not count:
        raise StylemotionError("the URDF has no <robot> element", path=path)
    return text


def _sole_frames(robot) -> dict:
    """side -> (parent joint name, 4x4 placement of the sole frame in that joint's frame)."""
    import pinocchio as pin
    frames = robot.config.get("frames", {})
    out = {}
    for side in ("left", "right"):
        name = frames.get(f"{side}_foot")
        if not name or not robot.model.existFrame(name):
            raise StylemotionError(f"robot.toml [frames] {side}_foot names no frame of the model",
                                   where=f"robot {robot.name}")
        frame = robot.model.frames[robot.model.getFrameId(name)]
        placement: pin.SE3 = frame.placement
        out[side] = (robot.model.names[frame.parentJoint], placement.homogeneous.copy())
    return out


def _cluster(vertices: np.ndarray, faces: np.ndarray, cell: np.ndarray):
    """Vertex clustering: vertices snapped to a ``cell`` grid, duplicates merged,
    collapsed faces dropped (trimesh.Trimesh)."""
    import trimesh

    snapped = np.round(vertices / cell) * cell
    simple = trimesh.Trimesh(snapped, faces, process=True)   # merges vertices
    simple.update_faces(simple.nondegenerate_faces())
    simple.update_faces(simple.unique_faces())
    simple.remove_unreferenced_vertices()
    return simple


def _decimate(vertices: np.ndarray, faces: np.ndarray, face_count: int):
    """Quadric edge-collapse decimation to about ``face_count`` faces (the
    fast-simplification package); None when that package is not installed."""
    import trimesh

    try:
        from fast_simplification import simplify
    except ImportError:
        return None
    mesh = trimesh.Trimesh(vertices, faces, process=True)     # merges STL's split vertices
    if face_count >= len(mesh.faces):
        return mesh
    points, triangles = simplify(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32),
                                 target_count=int(face_count), agg=DECIMATE_AGG)
    return trimesh.Trimesh(points, triangles, process=True)


@functools.lru_cache(maxsize=512)
def _simplified(file: str, scale: tuple, cell_m: float, visual_fraction: float):
    """(clustered, decimated or None) copies of one mesh file; cached, because every
    scene variant (free / fixed base) of a robot simplifies the same files."""
    import trimesh

    try:
        loaded = trimesh.load(file, force="mesh", process=False)
    except (OSError, ValueError) as error:
        raise StylemotionError(f"cannot read a robot mesh: {error}", path=file) from error
    vertices, faces = np.asarray(loaded.vertices, float), np.asarray(loaded.faces)
    scale = np.asarray(scale, float)
    cell = cell_m / np.where(scale > 0, scale, 1.0)
    clustered = _cluster(vertices, faces, cell)
    if len(clustered.faces) < 4:
        return None, None
    decimated = None
    if visual_fraction > 0:
        decimated = _decimate(vertices, faces, max(4, round(visual_fraction * len(clustered.faces))))
        if decimated is not None and len(decimated.faces) < 4:
            decimated = None
    return clustered, decimated


def _simplify_meshes(spec: mujoco.MjSpec, cell_m: float,
                     visual_fraction: float = VISUAL_FACE_FRACTION) -> None:
    """Replace every mesh file by a simplified copy: collision meshes by vertex
    clustering on a ``cell_m`` grid, visual meshes by quadric decimation.

    The example-robot-data meshes are CAD exports (TALOS ~160 k, G1 ~290 k faces);
    software GL spends most of a frame on them. Collision meshes only matter as
    MuJoCo's convex hulls, which a 4 mm grid keeps. Visual meshes keep
    ``visual_fraction`` of the faces that grid would keep (so a mesh keeps faces in
    proportion to its detail at 4 mm, not to how finely its CAD export is
    tessellated), chosen by quadric decimation, which keeps surfaces smooth where
    clustering leaves grid steps that shading shows. A mesh that both a visual and a
    collision geom use is split in two, so the physics never sees the visual copy.
    Without fast-simplification the visual meshes are clustered like the rest."""
    visual_users: dict = {}
    collision_users: dict = {}
    for geom in spec.geoms:
        if geom.type != mujoco.mjtGeom.mjGEOM_MESH or not geom.meshname:
            continue
        is_visual = geom.contype == 0 and geom.conaffinity == 0 and geom.group == 1
        (visual_users if is_visual else collision_users).setdefault(geom.meshname, []).append(geom)

    for mesh in list(spec.meshes):
        if not mesh.file:
            continue
        visual = visual_users.get(mesh.name, [])
        clustered, decimated = _simplified(mesh.file, tuple(np.abs(np.asarray(mesh.scale, float))),
                                           float(cell_m), float(visual_fraction) if visual else 0.0)
        if clustered is None:       # a tiny part: keep it as it is
            continue
        file_name = mesh.file
        mesh.file = ""
        if decimated is None or not collision_users.get(mesh.name):
            chosen = clustered if decimated is None else decimated
            mesh.uservert = chosen.vertices.astype(np.float32).ravel().tolist()
            mesh.userface = chosen.faces.astype(np.int32).ravel().tolist()
            continue
        mesh.uservert = clustered.vertices.astype(np.float32).ravel().tolist()
        mesh.userface = clustered.faces.astype(np.int32).ravel().tolist()
        copy_ = spec.add_mesh(name=f"{mesh.name}{VISUAL_MESH_SUFFIX}")
        for attribute in ("scale", "refpos", "refquat", "inertia", "smoothnormal", "maxhullvert"):
            setattr(copy_, attribute, getattr(mesh, attribute))
        copy_.uservert = decimated.vertices.astype(np.float32).ravel().tolist()
        copy_.userface = decimated.faces.astype(np.int32).ravel().tolist()
        copy_.info = file_name
        for geom in visual:
            geom.meshname = copy_.name


def _look_at_quat(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera quaternion (w,x,y,z) looking from eye to target (camera looks along -z)."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    mat = np.column_stack([right, cam_up, -forward])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.ravel())
    return quat


def _decorate(spec: mujoco.MjSpec, height_m: float) -> None:
    """Floor with a grid, sky, lights and the two cameras."""
    spec.visual.global_.offwidth = MAX_RENDER_SIZE[0]
    spec.visual.global_.offheight = MAX_RENDER_SIZE[1]
    # Software GL (llvmpipe) is the common case: no multisampling (halves the frame
    # rate); shadows and the floor reflection are switched on per render if wanted.
    spec.visual.quality.shadowsize = 2048
    spec.visual.quality.offsamples = 0
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.map.znear = 0.01

    sky = spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                           rgb1=[0.55, 0.65, 0.78], rgb2=[0.1, 0.12, 0.16], width=256, height=256)
    del sky
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, mark=mujoco.mjtMark.mjMARK_EDGE,
                     rgb1=[0.32, 0.34, 0.37], rgb2=[0.27, 0.29, 0.32], markrgb=[0.75, 0.78, 0.8],
                     width=512, height=512)
    floor_material = spec.add_material(name="floor")
    # 0.5 m squares: texrepeat counts squares per metre-ish (texuniform=True).
    floor_material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    floor_material.texuniform = True
    floor_material.texrepeat = [2.0, 2.0]
    floor_material.reflectance = 0.05

    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                   size=[FLOOR_SIZE_M, FLOOR_SIZE_M, 0.5], material="floor",
                   contype=_FLOOR_BIT, conaffinity=_ROBOT_BIT, group=0,
                   friction=[1.0, 0.01, 0.001], condim=3)
    world.add_light(name="key", pos=[2.0, -2.0, 4.0], dir=[-0.4, 0.4, -0.8], castshadow=True,
                    diffuse=[0.6, 0.6, 0.6], specular=[0.2, 0.2, 0.2])
    world.add_light(name="fill", pos=[-2.0, 2.0, 3.0], dir=[0.4, -0.4, -0.8], castshadow=False,
                    diffuse=[0.3, 0.3, 0.3], specular=[0.0, 0.0, 0.0])

    # The performer faces +x: the front camera stands on +x looking back at the robot.
    centre = [0.0, 0.0, 0.55 * height_m]
    eye = [1.9 * height_m, 0.0, 0.6 * height_m]
    world.add_camera(name="front", pos=eye, quat=_look_at_quat(eye, centre), fovy=45.0)


def _build_spec(robot, fixed_base: bool, mesh_cell_m: float = 0.0,
                visual_face_fraction: float = VISUAL_FACE_FRACTION
                ) -> tuple[mujoco.MjSpec, dict]:
    spec = mujoco.MjSpec.from_string(_urdf_text(robot))
    if mesh_cell_m > 0:
        _simplify_meshes(spec, mesh_cell_m, visual_face_fraction)
    spec.modelname = f"stylemotion_{robot.name}"
    spec.option.timestep = TIMESTEP_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC   # normal force = first efc entry
    height_m = float(robot.config.get("robot", {}).get("height_m", 1.5))

    root = spec.worldbody.first_body()
    if root is None:
        raise StylemotionError("the URDF produced no body", path=robot.urdf_path)
    if fixed_base:
        # A mocap root stays a body of its own (not fused into the world) and stays
        # put; its pose can still be set through data.mocap_pos / mocap_quat.
        root.mocap = True
    else:
        root.add_freejoint(name=ROOT_JOINT)

    total_mass = float(sum(b.mass for b in spec.bodies))

    # Sole boxes in the body of each foot (the sole frame's parent joint's child body).
    soles = _sole_frames(robot)
    sole_cfg = robot.config.get("sole", {})
    try:
        x0, x1 = float(sole_cfg["x_min"]), float(sole_cfg["x_max"])
        y0, y1 = float(sole_cfg["y_min"]), float(sole_cfg["y_max"])
    except KeyError as error:
        raise StylemotionError(f"robot.toml [sole] lacks {error}", where=f"robot {robot.name}")
    joints_by_name = {j.name: j for j in spec.joints}
    foot_body_names = {}
    for side, (joint_name, placement) in soles.items():
        joint = joints_by_name.get(joint_name)
        if joint is None:
            raise StylemotionError(f"the {side} sole frame hangs on joint {joint_name}, "
                                   "which the MuJoCo model does not have", path=robot.urdf_path)
        body = joint.parent
        foot_body_names[side] = body.name
        rot, pos = placement[:3, :3], placement[:3, 3]
        # The sole frame's z may point into the foot or out of it; the box goes into
        # the foot, i.e. upwards in the world when the robot stands (checked below).
        centre_local = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
        box = body.add_geom(name=SOLE_GEOMS[side], type=mujoco.mjtGeom.mjGEOM_BOX,
                            size=[(x1 - x0) / 2, (y1 - y0) / 2, SOLE_THICKNESS_M / 2],
                            group=3, rgba=[0.9, 0.5, 0.1, 0.5], condim=3,
                            friction=[1.0, 0.01, 0.001])
        foot_body_names[side + "_box"] = (box, rot, pos, centre_local)

    # Body sets for the contact bits.
    parent_of = {}
    for body in spec.bodies:
        if body.name != "world":
            parent_of[body.name] = body.parent.name
    lower_leg = {}
    for side in ("left", "right"):
        chain, name = [], foot_body_names[side]
        for _ in range(3):          # foot, ankle/shin, knee: the parts that can meet
            chain.append(name)
            name = parent_of.get(name, "world")
            if name == "world":
                break
        lower_leg[side] = set(chain)

    for geom in spec.geoms:
        if geom.name == "floor":
            continue
        is_visual = geom.contype == 0 and geom.conaffinity == 0 and geom.group == 1
        if is_visual:
            geom.group = 1
            continue
        body_name = geom.parent.name
        geom.group = 3
        if geom.name in SOLE_GEOMS.values():
            geom.contype, geom.conaffinity = _ROBOT_BIT, _FLOOR_BIT
            continue
        if body_name in (foot_body_names["left"], foot_body_names["right"]):
            geom.contype = geom.conaffinity = 0   # the sole box replaces the foot meshes
            continue
        if body_name in lower_leg["left"]:
            geom.contype, geom.conaffinity = _ROBOT_BIT | _LEFT_BIT, _FLOOR_BIT | _RIGHT_BIT
        elif body_name in lower_leg["right"]:
            geom.contype, geom.conaffinity = _ROBOT_BIT | _RIGHT_BIT, _FLOOR_BIT | _LEFT_BIT
        else:
            geom.contype, geom.conaffinity = _ROBOT_BIT, _FLOOR_BIT
        geom.condim = 3

    # Servos on every actuated joint, named as the joint; targets clipped to its range.
    servo_joints = [j for j in spec.joints
                    if j.type in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)]
    full_effort_error, armature_per_nm = _servo_settings(robot)
    for joint in servo_joints:
        effort = float(joint.actfrcrange[1])
        if not (joint.actfrclimited != mujoco.mjtLimited.mjLIMITED_FALSE and effort > 0):
            effort = _FALLBACK_EFFORT_PER_KG * total_mass
            joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
            joint.actfrcrange = [-effort, effort]
        kp = effort / full_effort_error
        joint.armature = armature_per_nm * effort
        joint.damping = [_DAMPING_OVER_KP * kp, 0.0, 0.0]  # linear term only
        joint.frictionloss = 0.0
        act = spec.add_actuator(name=joint.name, target=joint.name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, dampratio=1.0)
        if joint.limited != mujoco.mjtLimited.mjLIMITED_FALSE and joint.range[1] > joint.range[0]:
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.ctrlrange = list(joint.range)
    # Feed-forward torque motors (ctrl 0 unless the physics check sets them); the
    # joint's effort limit clamps servo + feed-forward together.
    for joint in servo_joints:
        act = spec.add_actuator(name=joint.name + FEEDFORWARD_SUFFIX, target=joint.name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.group = 1

    # Tracking camera: follows the robot's centre of mass, fixed orientation.
    eye = np.array([1.05, -1.05, 0.2]) * height_m
    target = np.array([0.0, 0.0, -0.08 * height_m])
    root.add_camera(name="track", mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM, pos=eye,
                    quat=_look_at_quat(eye, target), fovy=45.0)
    _decorate(spec, height_m)
    return spec, foot_body_names


def _servo_settings(robot) -> tuple[float, float]:
    """(full-effort error in rad, armature per N m of effort) from robot.toml [sim]."""
    sim = robot.config.get("sim", {})
    values = []
    for key, default in (("servo_full_effort_error_rad", _FULL_EFFORT_ERROR_RAD),
                         ("armature_per_nm", _ARMATURE_PER_NM)):
        try:
            value = float(sim.get(key, default))
        except (TypeError, ValueError):
            value = float("nan")
        if not np.isfinite(value) or value <= 0:
            raise StylemotionError(f"robot.toml [sim] {key} must be a positive number, "
                                   f"not {sim.get(key)!r}", where=f"robot {robot.name}")
        values.append(value)
    return values[0], values[1]


def _place_sole_boxes(spec, model, robot, foot_info) -> None:
    """Put each sole box so its bottom face is the sole plane, pointing into the foot."""
    data = mujoco.MjData(model)
    _set_posture(model, data, robot, base_z=0.0)
    mujoco.mj_kinematics(model, data)
    for side in ("left", "right"):
        box, rot, pos, centre_local = foot_info[side + "_box"]
        body_id = model.body(foot_info[side]).id
        body_rot = data.xmat[body_id].reshape(3, 3)
        sole_z_world = (body_rot @ rot)[:, 2]
        into_foot = 1.0 if sole_z_world[2] > 0 else -1.0
        offset = centre_local + np.array([0.0, 0.0, into_foot * SOLE_THICKNESS_M / 2])
        box.pos = pos + rot @ offset
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).ravel())
        box.quat = quat


def _set_posture(model, data, robot, base_z: float) -> None:
    data.qpos[:] = model.qpos0
    names = list(robot.joint_names)
    for name, value in zip(names, robot.default_q):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid >= 0:
            data.qpos[model.jnt_qposadr[jid]] = value
    free = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
    if free >= 0:
        adr = model.jnt_qposadr[free]
        data.qpos[adr:adr + 7] = [0.0, 0.0, base_z, 1.0, 0.0, 0.0, 0.0]


def lowest_sole_point(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """World z of the lowest corner of the two sole boxes (after kinematics)."""
    lowest = np.inf
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    for name in SOLE_GEOMS.values():
        gid = model.geom(name).id
        corners = data.geom_xpos[gid] + (signs * model.geom_size[gid]) @ data.geom_xmat[gid].reshape(3, 3).T
        lowest = min(lowest, float(corners[:, 2].min()))
    return lowest


def _build_model(robot, fixed_base: bool, mesh_cell_m: float,
                 visual_face_fraction: float) -> mujoco.MjModel:
    spec, foot_info = _build_spec(robot, fixed_base, mesh_cell_m, visual_face_fraction)
    model = spec.compile()
    _place_sole_boxes(spec, model, robot, foot_info)
    model = spec.compile()
    # Start height: the lowest sole point exactly on the floor, found by kinematics.
    data = mujoco.MjData(model)
    _set_posture(model, data, robot, base_z=0.0)
    mujoco.mj_kinematics(model, data)
    root_body = model.body(spec.worldbody.first_body().name).id
    if fixed_base:
        # A fixed base hangs where the standing robot's base would be.
        spec.worldbody.first_body().pos = [0.0, 0.0, -lowest_sole_point(model, data)]
        model = spec.compile()
        data = mujoco.MjData(model)
        _set_posture(model, data, robot, base_z=0.0)
        mujoco.mj_kinematics(model, data)
        height = float(data.xpos[root_body][2])
    else:
        height = -lowest_sole_point(model, data)
        _set_posture(model, data, robot, base_z=height)
    ctrl = np.array([0.0 if model.actuator(a).name.endswith(FEEDFORWARD_SUFFIX)
                     else data.qpos[model.jnt_qposadr[model.actuator_trnid[a, 0]]]
                     for a in range(model.nu)])
    spec.add_key(name="default", qpos=data.qpos.copy(), ctrl=ctrl)
    model = spec.compile()
    model.stat.center[:] = [0.0, 0.0, height * 0.55]
    return model


# Compiled models by robot contents; compiling the meshes takes ~0.5-1 s per robot.
_CACHE: dict = {}


def scene(robot, fixed_base: bool = False, mesh_cell_m: float = MESH_CELL_M,
          visual_face_fraction: float = VISUAL_FACE_FRACTION) -> mujoco.MjModel:
    """The MuJoCo model of ``robot`` (a stylemotion.robot.RobotModel) standing on a floor.

    ``fixed_base=True`` holds the root link where the standing robot's base would be
    (a mocap body: for upper-body style motions). ``mesh_cell_m`` simplifies the
    meshes by vertex clustering on that grid (0: the original meshes);
    ``visual_face_fraction`` decimates the visual meshes to that share of the grid's
    face count (0: visual meshes clustered like the collision ones). Each call
    returns a fresh copy of a cached model, so callers may change options freely.
    """
    key = (str(robot.name), str(robot.urdf_path), repr(sorted(robot.config.get("sole", {}).items())),
           repr(sorted(robot.config.get("frames", {}).items())), tuple(np.round(robot.default_q, 9)),
           _servo_settings(robot))
    key += (bool(fixed_base), float(mesh_cell_m), float(visual_face_fraction))
    if key not in _CACHE:
        _CACHE[key] = _build_model(robot, bool(fixed_base), float(mesh_cell_m),
                                   float(visual_face_fraction))
    return copy.deepcopy(_CACHE[key])


def scene_info(model: mujoco.MjModel) -> SceneInfo:
    """Indices of the parts of a model made by :func:`scene`."""
    free = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
    sole = {side: model.geom(name).id for side, name in SOLE_GEOMS.items()}
    feet = {side: int(model.geom_bodyid[g]) for side, g in sole.items()}
    servos = [a for a in range(model.nu) if not model.actuator(a).name.endswith(FEEDFORWARD_SUFFIX)]
    joint_ids = model.actuator_trnid[servos, 0]
    root_body = int(model.body_rootid[feet["left"]])
    key = model.key("default").id
    if free >= 0:
        height = float(model.key_qpos[key, model.jnt_qposadr[free] + 2])
    else:
        height = float(model.body_pos[root_body][2])
    return SceneInfo(
        root_body=root_body, fixed_base=free < 0, foot_bodies=feet, sole_geoms=sole,
        floor_geom=model.geom("floor").id,
        joint_names=tuple(model.joint(int(j)).name for j in joint_ids),
        qpos_adr=model.jnt_qposadr[joint_ids].copy(), dof_adr=model.jnt_dofadr[joint_ids].copy(),
        servo_actuators=np.array(servos, int),
        feedforward_actuators=np.array(
            [model.actuator(model.joint(int(j)).name + FEEDFORWARD_SUFFIX).id for j in joint_ids], int),
        nominal_base_height=height)


def qpos_from_motion(model: mujoco.MjModel, motion: RobotMotion) -> np.ndarray:
    """MuJoCo qpos (F, nq) of every frame of ``motion``.

    Free joint: base_pos then base_quat (w,x,y,z, MuJoCo's order too); hinge joints
    by URDF name. Joints of the model that the motion does not drive keep the default
    posture; a fixed-base model ignores the base pose.
    """
    key = model.key("default").id
    out = np.tile(model.key_qpos[key], (motion.n_frames, 1))
    free = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
    if free >= 0:
        adr = model.jnt_qposadr[free]
        out[:, adr:adr + 3] = motion.base_pos
        quat = motion.base_quat / np.linalg.norm(motion.base_quat, axis=1, keepdims=True)
        out[:, adr + 3:adr + 7] = quat
    unknown = []
    for col, name in enumerate(motion.joint_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            unknown.append(name)
            continue
        out[:, model.jnt_qposadr[jid]] = motion.q[:, col]
    if unknown:
        raise StylemotionError(
            f"the motion drives joints the robot does not have: {', '.join(unknown[:5])}"
            + (" ..." if len(unknown) > 5 else "") + " (was it made for another robot?)")
    return out


def qpos_order(model: mujoco.MjModel) -> list[str]:
    """Names of the qpos entries in MuJoCo order: root_x.. root_qw.. then joint names."""
    names = []
    for j in range(model.njnt):
        name = model.joint(j).name
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            names += [f"{name}_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        elif model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL:
            names += [f"{name}_{c}" for c in ("qw", "qx", "qy", "qz")]
        else:
            names.append(name)
    return names
