"""Every robot motion format, written for the real TALOS model and read back.

Round trips to 1e-6 rad / 1e-6 m; the GMR pickle's keys, shapes and x,y,z,w order;
the npz qpos order against MuJoCo's own compiled model; the BVH's forward kinematics
against pinocchio's.
"""
from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from stylemotion.errors import StylemotionError
from stylemotion.export import (FORMAT_NAMES, FORMATS, export, format_table_markdown,
                                output_paths, read_csv, write_csv)
from stylemotion.export.bvh_robot import read_bvh
from stylemotion.export.choreonoid_seq import read_seq
from stylemotion.export.common import zmp_world
from stylemotion.export.mujoco_qpos import read_gmr, read_npz
from stylemotion.export.openhrp import read_openhrp
from stylemotion.motion import RobotMotion

RATE = 120.0
FRAMES = 180
TOL = 1e-6


@pytest.fixture(scope="module")
def robot():
    from stylemotion.robot import load_robot
    return load_robot("talos")


def dance(robot, frames=FRAMES, rate=RATE, zmp=None) -> RobotMotion:
    """The default posture plus one sinusoid per joint inside the safety band, on a
    base that walks forward, sways and turns (roll, pitch and yaw all non-zero)."""
    t = np.arange(frames) / rate
    n = len(robot.joint_names)
    # Smooth (no clipping kinks, which would put acceleration spikes into the ZMP):
    # the centre moves inward where the default posture sits near a band edge.
    amp = 0.25 * (robot.safe_upper - robot.safe_lower) / 2
    centre = np.clip(robot.default_q, robot.safe_lower + amp, robot.safe_upper - amp)
    q = centre + amp * np.sin(2 * np.pi * 0.8 * t[:, None] + np.arange(n))
    assert np.all(q >= robot.safe_lower) and np.all(q <= robot.safe_upper)
    base = np.column_stack([0.2 * t, 0.03 * np.sin(2 * np.pi * 0.5 * t),
                            robot.standing_base_height - 0.02 * (1 - np.cos(2 * np.pi * t))])
    rpy = np.column_stack([0.05 * np.sin(2 * np.pi * t), 0.08 * np.sin(np.pi * t),
                           0.6 * np.sin(0.5 * np.pi * t)])
    quat = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_quat()[:, [3, 0, 1, 2]]
    metadata = {} if zmp is None else {"zmp": zmp}
    return RobotMotion(rate, base, quat, robot.joint_names, q, metadata=metadata)


@pytest.fixture(scope="module")
def written(robot, tmp_path_factory):
    folder = tmp_path_factory.mktemp("formats")
    motion = dance(robot)
    paths = export(motion, robot, folder / "dance_talos_1.00", FORMAT_NAMES)
    return motion, folder / "dance_talos_1.00", paths


def same_rotation(quat_a_wxyz, quat_b_wxyz) -> float:
    """Largest |dot| defect between two quaternion sequences (sign-free)."""
    dots = np.abs(np.sum(np.asarray(quat_a_wxyz) * np.asarray(quat_b_wxyz), axis=1))
    return float(np.max(1.0 - dots))


def test_export_writes_every_extension_of_every_format(written):
    motion, stem, paths = written
    assert [p.name for p in paths] == [
        "dance_talos_1.00" + ext for name in FORMAT_NAMES for ext in FORMATS[name].extensions]
    assert paths == output_paths(stem, FORMAT_NAMES)
    assert all(p.stat().st_size > 0 for p in paths)
    assert not [p for p in stem.parent.iterdir() if p.name.endswith(".tmp")]


def test_csv_round_trip(written):
    motion, stem, _ = written
    back = read_csv(str(stem) + ".csv")
    assert back.joint_names == motion.joint_names
    assert np.max(np.abs(back.q - motion.q)) < TOL
    assert np.max(np.abs(back.base_pos - motion.base_pos)) < TOL
    assert same_rotation(back.base_quat, motion.base_quat) < TOL


def _rewrite_csv(src, dst, edit):
    """src's CSV with edit(header list, rows list of lists) applied, written to dst."""
    lines = open(src).read().splitlines()
    header, rows = lines[0].split(","), [line.split(",") for line in lines[1:]]
    header, rows = edit(header, rows)
    with open(dst, "w") as handle:
        handle.write("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n")
    return dst


def test_a_csv_with_its_joint_columns_in_another_order_reads_by_name(written, robot, tmp_path):
    motion, stem, _ = written

    def reverse(header, rows):
        order = list(range(8)) + list(range(len(header) - 1, 7, -1))
        return [header[k] for k in order], [[r[k] for k in order] for r in rows]
    back = read_csv(_rewrite_csv(str(stem) + ".csv", tmp_path / "reversed.csv", reverse))
    assert back.joint_names == tuple(reversed(motion.joint_names))
    with pytest.raises(StylemotionError, match="another order"):
        robot.check_joint_names(back.joint_names)
    ordered = robot.in_joint_order(back)
    assert ordered.joint_names == robot.joint_names
    assert np.max(np.abs(ordered.q - motion.q)) < TOL

    def rename(header, rows):
        return header[:8] + ["foo_joint"] + header[9:], rows
    odd = read_csv(_rewrite_csv(str(stem) + ".csv", tmp_path / "odd.csv", rename))
    with pytest.raises(StylemotionError, match=f"missing {robot.joint_names[0]}.*not joints "
                                               "of talos: foo_joint"):
        robot.in_joint_order(odd)


@pytest.mark.parametrize("case, message", [
    ("header only", "0 frame"),
    ("a joint named twice", "named twice"),
    ("a quaternion of norm 2", "not a unit quaternion"),
])
def test_a_broken_csv_is_refused_with_what_is_wrong(written, tmp_path, case, message):
    motion, stem, _ = written

    def edit(header, rows):
        if case == "header only":
            return header, []
        if case == "a joint named twice":
            return header[:9] + [header[8]] + header[10:], rows
        rows = [list(r) for r in rows]
        rows[3][4] = str(2 * float(rows[3][4]))
        return header, rows
    path = _rewrite_csv(str(stem) + ".csv", tmp_path / "broken.csv", edit)
    with pytest.raises(StylemotionError, match=message):
        read_csv(path)


def test_a_long_motion_and_rounded_frame_times_read_back(tmp_path):
    # 9 significant digits rounded the time to 1e-5 s past 1000 s and the project's own
    # file did not read back; other tools round frame times (to the millisecond: 6 % of
    # a 120 Hz frame) and were refused as not uniform; a dropped frame still is
    rng = np.random.default_rng(2)
    n = 11001                                           # 1100 s at 10 Hz
    long = RobotMotion(rate_hz=10.0, base_pos=rng.normal(scale=0.05, size=(n, 3)),
                       base_quat=np.tile([1.0, 0, 0, 0], (n, 1)), joint_names=("a", "b"),
                       q=rng.normal(size=(n, 2)))
    back = read_csv(write_csv(long, tmp_path / "long.csv"))
    assert back.rate_hz == 10.0 and back.n_frames == n
    assert np.abs(back.q - long.q).max() < 1e-8

    def rounded(header, rows):
        return header, [[f"{float(r[0]):.3f}"] + list(r[1:]) for r in rows]
    m = RobotMotion(rate_hz=120.0, base_pos=np.zeros((400, 3)),
                    base_quat=np.tile([1.0, 0, 0, 0], (400, 1)), joint_names=("a",),
                    q=np.linspace(0, 1, 400)[:, None])
    path = write_csv(m, tmp_path / "m.csv")
    ms = read_csv(_rewrite_csv(path, tmp_path / "ms.csv", rounded))
    assert ms.rate_hz == 120.0 and ms.n_frames == 400

    def dropped(header, rows):
        return header, rows[:100] + rows[101:]
    with pytest.raises(StylemotionError, match="line 102.*not evenly spaced"):
        read_csv(_rewrite_csv(path, tmp_path / "dropped.csv", dropped))


def test_simulate_and_render_refuse_a_broken_csv_with_exit_status_2(written, tmp_path):
    from stylemotion.cli import main
    motion, stem, _ = written

    def edit(header, rows):
        return header[:-1], [r[:-1] for r in rows]
    path = _rewrite_csv(str(stem) + ".csv", tmp_path / "short.csv", edit)
    for args in (["simulate", str(path), "--robot", "talos"],
                 ["render", str(path), "--robot", "talos", "-o", str(tmp_path / "x.png")]):
        assert main(args) == 2
    assert not (tmp_path / "x.png").exists()


def test_a_csv_outside_the_robot_or_in_other_units_is_refused(written, tmp_path, capsys):
    from stylemotion.cli import main
    motion, stem, _ = written

    def far(header, rows):          # a knee at 10 rad: another robot's file, or degrees
        col = header.index("leg_left_4_joint")
        return header, [r[:col] + ["10"] + r[col + 1:] for r in rows]
    path = _rewrite_csv(str(stem) + ".csv", tmp_path / "far.csv", far)
    for args in (["simulate", str(path), "--robot", "talos"],
                 ["render", str(path), "--robot", "talos", "-o", str(tmp_path / "x.png")]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "leg_left_4_joint is at 10 rad" in err and "far.csv" in err
    assert not (tmp_path / "x.png").exists()

    def in_ms(header, rows):
        return header, [[repr(1000 * float(r[0]))] + r[1:] for r in rows]
    with pytest.raises(StylemotionError, match="is the time in seconds"):
        read_csv(_rewrite_csv(str(stem) + ".csv", tmp_path / "ms.csv", in_ms))
    png = tmp_path / "picture.csv"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    with pytest.raises(StylemotionError, match="not a text file"):
        read_csv(png)


def test_choreonoid_seq_round_trip_and_schema(written, robot):
    motion, stem, _ = written
    path = str(stem) + ".seq"
    doc = yaml.load(open(path), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    # The structure Choreonoid's BodyMotion reader (formatVersion 2) expects.
    assert (doc["type"], doc["content"], doc["formatVersion"]) == ("CompositeSeq", "BodyMotion", 2)
    assert doc["frameRate"] == RATE and doc["numFrames"] == FRAMES
    kinds = [(c["type"], c["content"]) for c in doc["components"]]
    assert kinds == [("MultiSE3Seq", "LinkPosition"), ("MultiValueSeq", "JointDisplacement"),
                     ("Vector3Seq", "ZMP")]
    for c in doc["components"]:
        assert c["numFrames"] == len(c["frames"]) == FRAMES
        assert all(isinstance(v, float) or isinstance(v, int)
                   for frame in c["frames"][:5] for v in np.ravel(frame).tolist())
    assert doc["components"][0]["SE3Format"] == "XYZQWQXQYQZ"
    assert doc["components"][0]["numParts"] == 1
    assert doc["components"][1]["numParts"] == len(robot.joint_names)

    back = read_seq(path)
    assert back["joint_names"] == list(robot.joint_names)
    assert np.max(np.abs(back["q"] - motion.q)) < TOL
    assert np.max(np.abs(back["base_pos"] - motion.base_pos)) < TOL
    assert same_rotation(back["base_quat"], motion.base_quat) < TOL
    assert np.max(np.abs(back["zmp"] - zmp_world(motion, robot))) < TOL


def test_planned_zmp_in_metadata_is_what_seq_and_openhrp_carry(robot, tmp_path):
    t = np.arange(FRAMES) / RATE
    planned = np.column_stack([0.2 * t + 0.01 * np.sin(7 * t), 0.05 * np.sin(3 * t)])
    motion = dance(robot, zmp=planned)
    export(motion, robot, tmp_path / "z", ["seq", "openhrp"])
    seq = read_seq(tmp_path / "z.seq")
    assert np.max(np.abs(seq["zmp"][:, :2] - planned)) < TOL
    assert np.max(np.abs(seq["zmp"][:, 2])) == 0.0
    hrp = read_openhrp(tmp_path / "z")
    assert np.max(np.abs(hrp["zmp_world"][:, :2] - planned)) < TOL
    assert np.max(np.abs(hrp["zmp_world"][:, 2])) < TOL


def test_zmp_of_a_still_robot_is_under_its_centre_of_mass(robot):
    motion = dance(robot)
    still = RobotMotion(RATE, np.tile(motion.base_pos[0], (40, 1)),
                        np.tile(motion.base_quat[0], (40, 1)), robot.joint_names,
                        np.tile(motion.q[0], (40, 1)))
    com = robot.com(robot.configuration(still.base_pos[0], still.base_quat[0], still.q[0]))
    zmp = zmp_world(still, robot)
    assert zmp.shape == (40, 3)
    assert np.max(np.abs(zmp[:, :2] - com[:2])) < 1e-6 and np.all(zmp[:, 2] == 0)


def test_openhrp_round_trip_and_root_relative_zmp(written, robot):
    motion, stem, _ = written
    lines = open(str(stem) + ".pos").read().splitlines()
    assert len(lines) == FRAMES and len(lines[0].split()) == 1 + len(robot.joint_names)
    assert all(re.fullmatch(r"[-+0-9.eE ]+", line) for line in lines[:10])   # numbers only
    back = read_openhrp(stem)
    assert np.max(np.abs(back["times"] - motion.times)) < 1e-7
    assert np.max(np.abs(back["q"] - motion.q)) < TOL
    assert np.max(np.abs(back["base_pos"] - motion.base_pos)) < TOL
    rot = Rotation.from_quat(motion.base_quat[:, [1, 2, 3, 0]]).as_matrix()
    assert np.max(np.abs(back["base_rot"] - rot)) < TOL
    # The .zmp rows are the world ZMP seen from the waist: R^T (zmp - p), by pinocchio.
    import pinocchio as pin
    world = zmp_world(motion, robot)
    expected = np.array([pin.SE3(rot[i], motion.base_pos[i]).actInv(world[i])
                         for i in range(FRAMES)])
    assert np.max(np.abs(back["zmp_root"] - expected)) < TOL
    assert np.max(np.abs(back["zmp_root"][:, 2] + motion.base_pos[:, 2])) < 0.1


def test_gmr_pickle_keys_shapes_and_xyzw(written, robot):
    motion, stem, _ = written
    with open(str(stem) + ".pkl", "rb") as handle:
        data = pickle.load(handle)
    assert {"fps", "root_pos", "root_rot", "dof_pos", "local_body_pos",
            "link_body_list"} <= set(data)
    n = len(robot.joint_names)
    assert data["fps"] == 120 and isinstance(data["fps"], int)
    assert data["root_pos"].shape == (FRAMES, 3)
    assert data["root_rot"].shape == (FRAMES, 4)
    assert data["dof_pos"].shape == (FRAMES, n)
    assert data["local_body_pos"] is None and data["link_body_list"] is None
    # x, y, z, w: the scalar part is last.
    assert np.max(np.abs(data["root_rot"][:, 3] - motion.base_quat[:, 0])) < TOL
    assert np.max(np.abs(data["root_rot"][:, :3] - motion.base_quat[:, 1:])) < TOL
    assert np.max(np.abs(data["root_pos"] - motion.base_pos)) < TOL
    back = read_gmr(str(stem) + ".pkl")
    for k, name in enumerate(back["dof_names"]):
        assert np.max(np.abs(back["dof_pos"][:, k] - motion.joint(name))) < TOL, name
    assert sorted(back["dof_names"]) == sorted(robot.joint_names)


def _mujoco_joint_order_from_urdf(urdf_path) -> list[str]:
    """MuJoCo's own joint order for the URDF (geometry removed: only the tree matters)."""
    import mujoco
    text = open(urdf_path).read()
    text = re.sub(r"<visual.*?</visual>|<collision.*?</collision>", "", text, flags=re.S)
    model = mujoco.MjModel.from_xml_string(text)
    return [model.joint(i).name for i in range(model.njnt)]


def test_npz_qpos_order_is_mujocos(written, robot):
    import mujoco
    from stylemotion.sim.scene import scene
    motion, stem, _ = written
    data = read_npz(str(stem) + ".npz")
    n = len(robot.joint_names)
    assert data["qpos"].shape == (FRAMES, 7 + n)
    assert data["fps"] == RATE and data["robot"] == "talos"
    order = _mujoco_joint_order_from_urdf(robot.urdf_path)
    assert data["joint_names"] == order
    # For TALOS MuJoCo's body-tree order is not pinocchio's: the reordering matters.
    assert order != list(robot.joint_names)
    assert np.max(np.abs(data["qpos"][:, :3] - motion.base_pos)) < TOL
    assert same_rotation(data["qpos"][:, 3:7], motion.base_quat) < TOL
    for k, name in enumerate(data["joint_names"]):
        assert np.max(np.abs(data["qpos"][:, 7 + k] - motion.joint(name))) < TOL, name
    # Physical check: MuJoCo posed by the qpos rows puts the feet and hands where
    # pinocchio puts them for the same motion frames.
    model = scene(robot)
    mj = mujoco.MjData(model)
    worst = 0.0
    for f in (0, FRAMES // 3, FRAMES - 1):
        mj.qpos[:] = data["qpos"][f]
        mujoco.mj_kinematics(model, mj)
        qfull = robot.configuration(motion.base_pos[f], motion.base_quat[f], motion.q[f])
        for link in ("leg_left_6_link", "leg_right_6_link", "arm_left_7_link", "arm_right_7_link"):
            pos, _ = robot.frame_pose(qfull, link)
            worst = max(worst, float(np.linalg.norm(mj.xpos[model.body(link).id] - pos)))
    assert worst < TOL


def test_bvh_forward_kinematics_matches_pinocchio(written, robot):
    import pinocchio as pin
    motion, stem, _ = written
    bvh = read_bvh(str(stem) + ".bvh")
    model = robot.model
    assert len(bvh.names) == model.njoints - 1           # one BVH joint per moving link
    assert bvh.names[0] == robot.config["robot"]["root_link"]
    assert len(bvh.channels[0]) == 6 and all(len(c) == 3 for c in bvh.channels[1:])
    assert abs(bvh.frame_time - 1 / RATE) < 1e-12 and len(bvh.frames) == FRAMES
    world = bvh.world_transforms()
    data = model.createData()
    worst_pos = worst_rot = worst_end = 0.0
    frames_by_name = {f.name: i for i, f in enumerate(model.frames)}
    for f in range(0, FRAMES, 7):
        qfull = robot.configuration(motion.base_pos[f], motion.base_quat[f], motion.q[f])
        pin.forwardKinematics(model, data, qfull)
        pin.updateFramePlacements(model, data)
        for k, name in enumerate(bvh.names):
            oMf = data.oMf[frames_by_name[name]]           # the link frame of that name
            worst_pos = max(worst_pos, float(np.linalg.norm(world[f, k, :3, 3] - oMf.translation)))
            worst_rot = max(worst_rot, float(np.max(np.abs(world[f, k, :3, :3] - oMf.rotation))))
        for k, offset in bvh.end_sites.items():
            end = world[f, k, :3, :3] @ offset + world[f, k, :3, 3]
            parent = model.frames[frames_by_name[bvh.names[k]]].parentJoint
            candidates = [data.oMf[i].translation for i, fr in enumerate(model.frames)
                          if fr.parentJoint == parent]
            worst_end = max(worst_end, min(float(np.linalg.norm(end - c)) for c in candidates))
    assert worst_pos < 1e-3 and worst_rot < 1e-6 and worst_end < 1e-3
    # The file is Y-up as BVH viewers expect: the standing robot's root is high on Y.
    assert bvh.frames[0, 1] == pytest.approx(motion.base_pos[0, 2], abs=TOL)


def test_bvh_reads_the_same_in_the_capture_reader(written):
    """An independent BVH parser (the capture importer's) sees the same skeleton motion."""
    capture_bvh = pytest.importorskip("stylemotion.capture.bvh")
    motion, stem, _ = written
    text = open(str(stem) + ".bvh").read()
    hierarchy, motion_line = capture_bvh.parse_hierarchy(text)
    parsed = capture_bvh.parse_motion(text, hierarchy, motion_line)
    _, positions = capture_bvh.forward_kinematics(hierarchy, parsed.values)
    ours = read_bvh(str(stem) + ".bvh")
    assert hierarchy.names == ours.names
    assert abs(parsed.rate_hz - RATE) < 1e-6 and len(parsed.values) == FRAMES
    assert np.max(np.abs(positions - ours.global_transforms()[:, :, :3, 3])) < 1e-9


def test_export_rate_resamples_every_format_and_the_planned_zmp(robot, tmp_path):
    t = np.arange(FRAMES) / RATE
    motion = dance(robot, zmp=np.column_stack([t, 0 * t]))
    export(motion, robot, tmp_path / "r", ["csv", "seq", "openhrp", "npz", "bvh"], rate_hz=60.0)
    expected = int(np.floor((FRAMES - 1) / RATE * 60.0 + 1e-9)) + 1
    assert read_csv(tmp_path / "r.csv").n_frames == expected
    seq = read_seq(tmp_path / "r.seq")
    assert seq["rate_hz"] == 60.0 and len(seq["q"]) == expected
    assert np.max(np.abs(seq["zmp"][:, 0] - np.arange(expected) / 60.0)) < TOL
    assert len(read_openhrp(tmp_path / "r")["q"]) == expected
    assert read_npz(tmp_path / "r.npz")["fps"] == 60.0
    bvh = read_bvh(tmp_path / "r.bvh")
    assert len(bvh.frames) == expected and abs(bvh.frame_time - 1 / 60) < 1e-12


def test_a_failed_write_keeps_the_previous_file(written, robot, monkeypatch):
    motion, stem, _ = written
    path = str(stem) + ".bvh"
    before = open(path, "rb").read()

    def die(fd):
        raise OSError("disk full")
    monkeypatch.setattr(os, "fsync", die)
    shifted = RobotMotion(RATE, motion.base_pos + 1.0, motion.base_quat, motion.joint_names, motion.q)
    with pytest.raises(OSError):
        export(shifted, robot, stem, ["bvh"])
    monkeypatch.undo()
    assert open(path, "rb").read() == before
    assert not [p for p in stem.parent.iterdir() if p.name.endswith(".tmp")]


def test_user_errors(robot, tmp_path):
    motion = dance(robot, frames=10)
    with pytest.raises(StylemotionError, match="unknown format 'fbx': choose from csv, seq"):
        export(motion, robot, tmp_path / "x", ["csv", "fbx"])
    alien = RobotMotion(RATE, motion.base_pos, motion.base_quat,
                        motion.joint_names[:-1] + ("tail_joint",), motion.q)
    for name in ("seq", "openhrp", "gmr", "npz", "bvh"):
        with pytest.raises(StylemotionError, match="tail_joint"):
            export(alien, robot, tmp_path / "x", [name])
    bad_zmp = dance(robot, frames=10, zmp=np.zeros((3, 2)))
    with pytest.raises(StylemotionError, match="planned ZMP has shape"):
        export(bad_zmp, robot, tmp_path / "x", ["seq"])


def test_format_table_has_one_row_per_format():
    table = format_table_markdown().splitlines()
    assert len(table) == 2 + len(FORMATS)
    for line, name in zip(table[2:], FORMATS):
        assert line.startswith(f"| `{name}` |") and line.count("|") == 6


def test_a_motion_exported_at_a_controller_rate_keeps_its_balance(tmp_path):
    # generate --rate 500 (a robot's control rate) interpolated linearly: the velocity
    # piecewise constant, the accelerations impulses at every 120 Hz frame, and the
    # ZMP of the exported file up to 26 cm outside the soles (TALOS's sample at 1.0)
    from stylemotion import balance, pipeline
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    project = Path(__file__).resolve().parents[1] / "projects" / "folk_dance.smproj"
    gen = pipeline.generate(pipeline.project_from_input(project, robot="talos"), tempo=1.0,
                            robot="talos")
    back = read_csv(write_csv(gen.motion, tmp_path / "fast.csv", rate_hz=500.0))
    assert back.rate_hz == pytest.approx(500.0)
    robot = gen.robot
    assert AngleLimit().ratio(back, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(back, robot).max() <= 0.65 + 1e-6
    planned = gen.motion.metadata["contact"]
    contact = planned[np.minimum(np.round(back.times * gen.motion.rate_hz).astype(int),
                                 len(planned) - 1)]
    zmp = balance.zmp_from_motion(back, robot)
    margins = balance.zmp_margins(zmp, balance.support_track(back, robot, contact=contact))
    assert margins[contact.any(axis=1)].min() >= -0.01
