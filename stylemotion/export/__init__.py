"""Robot motion files, one writer (and reader) per format.

Format names used everywhere (CLI ``--formats``/``--format``, batch, the app):
see ``FORMATS``. ``export(motion, robot, path_stem, formats)`` writes several at once.
Every file is written atomically (a crash never leaves a half-written output).
Heavy libraries (pinocchio, MuJoCo, scipy) are imported only when a writer runs.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from stylemotion.errors import StylemotionError
from stylemotion.export.csv_motion import read_csv, write_csv


@dataclass(frozen=True)
class FormatInfo:
    name: str
    extensions: tuple[str, ...]
    description: str            # what it is for
    readers: str                # who reads it
    conventions: str            # units and conventions
    writer: Callable            # writer(motion, robot, path_stem, rate_hz=None) -> list[Path]
    needs_robot: bool = True


def _csv(motion, robot, path_stem, rate_hz=None) -> list[Path]:
    return [write_csv(motion, Path(str(path_stem) + ".csv"), rate_hz=rate_hz)]


def _lazy(module: str, function: str) -> Callable:
    def call(*args, **kwargs):
        import importlib
        return getattr(importlib.import_module(f"stylemotion.export.{module}"), function)(
            *args, **kwargs)
    call.__name__ = function
    return call


FORMATS: dict[str, FormatInfo] = {info.name: info for info in (
    FormatInfo(
        "csv", (".csv",),
        "The Stylemotion motion contract: one table a script can read anywhere.",
        "Python/NumPy, pandas, spreadsheets, any robot team's own loader.",
        "Header time,base_x,base_y,base_z,base_qw,base_qx,base_qy,base_qz, then one column "
        "per URDF joint (exact URDF names). Seconds, metres, radians; quaternion w,x,y,z; "
        "world z-up, floor z=0; uniform time step.",
        _csv, needs_robot=False),
    FormatInfo(
        "seq", (".seq",),
        "Choreonoid body motion (standard body motion file, formatVersion 2, YAML).",
        "Choreonoid (File > Load > Body Motion) and its choreography/balancer plug-ins.",
        "CompositeSeq/BodyMotion with MultiSE3Seq LinkPosition (root link, SE3Format "
        "XYZQWQXQYQZ: m, quaternion w,x,y,z, world), MultiValueSeq JointDisplacement (rad, "
        "robot joint order, names in the top-level jointNames key) and Vector3Seq ZMP "
        "(m, world frame, isRootRelative false); frameRate = export rate.",
        _lazy("choreonoid_seq", "write_seq")),
    FormatInfo(
        "openhrp", (".pos", ".waist", ".zmp"),
        "OpenHRP/hrpsys-base sequence files for SequencePlayer.loadPattern(basename).",
        "hrpsys-base SequencePlayer (seqplay), OpenHRP3 samples, JSK/AIST robot stacks.",
        "Whitespace text, no header, first column time (s from 0). .pos: joint angles "
        "(rad) in robot joint order; .waist: root link x y z (m) and roll pitch yaw (rad, "
        "R = Rz(yaw) Ry(pitch) Rx(roll)) in the world; .zmp: ZMP x y z (m) in the root "
        "link (waist) frame.",
        _lazy("openhrp", "write_openhrp")),
    FormatInfo(
        "gmr", (".pkl",),
        "Robot motion pickle as General Motion Retargeting (GMR) saves it.",
        "GMR's viewers and the RL motion-tracking pipelines built on it (TWIST, "
        "BeyondMimic-style trainers).",
        "dict: fps, root_pos (F,3) m, root_rot (F,4) quaternion x,y,z,w, dof_pos (F,N) rad "
        "in MuJoCo joint order, local_body_pos and link_body_list None, dof_names (N). "
        "World z-up.",
        _lazy("mujoco_qpos", "write_gmr")),
    FormatInfo(
        "npz", (".npz",),
        "MuJoCo qpos trajectory: replay with data.qpos[:] = qpos[i].",
        "MuJoCo scripts, mjlab/MuJoCo Playground style trainers, NumPy.",
        "qpos (F, 7+N): base x y z (m), base quaternion w,x,y,z, joints (rad) in the MuJoCo "
        "model's joint order; joint_names (N), qpos_names (7+N), fps, time (F) s, robot.",
        _lazy("mujoco_qpos", "write_npz")),
    FormatInfo(
        "bvh", (".bvh",),
        "The robot's kinematic tree as a BVH skeleton, to view the motion in Blender.",
        "Blender (File > Import > Motion Capture, default settings), MotionBuilder, "
        "any BVH viewer.",
        "One BVH joint per moving link (named after it), OFFSET = URDF joint origin, "
        "channels Zrotation Yrotation Xrotation in degrees (the link's rotation relative "
        "to its parent), root with 6 channels. Metres; Y-up as BVH usually is: BVH (X,Y,Z) "
        "= world (x, z, -y), so Blender's default import shows it z-up.",
        _lazy("bvh_robot", "write_bvh")),
)}

FORMAT_NAMES: tuple[str, ...] = tuple(FORMATS)


def parse_formats(text_or_list) -> list[str]:
    """'csv,seq' or ['csv', 'seq'] -> checked names (each once, in the given order)."""
    items = text_or_list.split(",") if isinstance(text_or_list, str) else list(text_or_list)
    names = []
    for item in (i.strip().lower() for i in items):
        if not item:
            continue
        if item not in FORMATS:
            raise StylemotionError(f"unknown format '{item}': choose from {', '.join(FORMAT_NAMES)}")
        if item not in names:
            names.append(item)
    if not names:
        raise StylemotionError(f"no format given: choose from {', '.join(FORMAT_NAMES)}")
    return names


def output_paths(path_stem, formats) -> list[Path]:
    """The files ``export`` would write (for up-to-date checks in batch export)."""
    return [Path(str(path_stem) + ext) for name in parse_formats(formats)
            for ext in FORMATS[name].extensions]


def export(motion, robot, path_stem, formats, rate_hz: float | None = None) -> list[Path]:
    """Write ``motion`` in each format to ``path_stem`` + the format's extensions.

    ``robot``: a stylemotion.robot.RobotModel or a robot name (only ``csv`` needs none).
    ``rate_hz`` resamples (default: the motion's rate). Returns the files written."""
    names = parse_formats(formats)
    if robot is not None and isinstance(robot, (str, Path)) and any(
            FORMATS[n].needs_robot for n in names):
        from stylemotion.export.common import robot_model
        robot = robot_model(robot)
    if rate_hz is not None:
        # Resample once for every format (the ZMP in metadata travels along).
        from stylemotion.export.common import prepared
        motion = prepared(motion, rate_hz)
    paths: list[Path] = []
    for name in names:
        paths += FORMATS[name].writer(motion, robot, path_stem)
    return paths


def format_table_markdown() -> str:
    """The README table: one row per format."""
    rows = ["| Format | Files | What it is for | Who reads it | Units and conventions |",
            "|---|---|---|---|---|"]
    for info in FORMATS.values():
        rows.append(f"| `{info.name}` | {', '.join(f'`{e}`' for e in info.extensions)} | "
                    f"{info.description} | {info.readers} | {info.conventions} |")
    return "\n".join(rows)


__all__ = ["FORMATS", "FORMAT_NAMES", "FormatInfo", "export", "format_table_markdown",
           "output_paths", "parse_formats", "read_csv", "write_csv"]
