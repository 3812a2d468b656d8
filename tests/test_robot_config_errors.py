"""A robot named on the command line, and a user's robot.toml (found by the adversarial
campaign adv2): a bare built-in name is the built-in robot whatever folders the working
directory holds; a wrong type, a missing table or an impossible figure in a robot.toml
is a StylemotionError naming the file and the key when the robot is loaded, never a
traceback there or later (IK, MuJoCo)."""
from __future__ import annotations

import re

import pytest

from stylemotion.errors import StylemotionError
from stylemotion.robot import load_robot
from stylemotion.robot.config import ROBOTS_DIR, resolve_robot_toml


def test_a_folder_named_like_a_robot_does_not_shadow_it(tmp_path, monkeypatch):
    # batch writes OUT/<project>/talos/: run from there, "--robot talos" read the folder
    (tmp_path / "talos").mkdir()
    (tmp_path / "G1").mkdir()
    monkeypatch.chdir(tmp_path)
    assert resolve_robot_toml("talos") == ROBOTS_DIR / "talos" / "robot.toml"
    assert resolve_robot_toml("G1") == ROBOTS_DIR / "g1" / "robot.toml"
    assert load_robot("talos").name == "talos"
    # written as a path it is the folder, which holds no robot.toml
    for text in ("./talos", "talos/", str(tmp_path / "talos")):
        with pytest.raises(StylemotionError, match="no robot description"):
            resolve_robot_toml(text)


def test_a_path_is_a_path_and_a_folder_with_a_robot_toml_is_read(tmp_path, monkeypatch):
    mine = tmp_path / "mybot"
    mine.mkdir()
    (mine / "robot.toml").write_bytes((ROBOTS_DIR / "talos" / "robot.toml").read_bytes())
    monkeypatch.chdir(tmp_path)
    assert resolve_robot_toml("mybot").resolve() == mine / "robot.toml"   # not built in
    assert resolve_robot_toml("./mybot").resolve() == mine / "robot.toml"
    # a path that is not there says so (it was "unknown robot 'a/b'")
    for text in ("a/b", "x.toml"):
        with pytest.raises(StylemotionError, match="no robot description"):
            resolve_robot_toml(text)
    with pytest.raises(StylemotionError, match=re.escape("unknown robot 'asimo'")):
        resolve_robot_toml("asimo")


TALOS_TOML = (ROBOTS_DIR / "talos" / "robot.toml").read_text()


def _edited(tmp_path, old: str, new: str, count: int = 1):
    """robots/talos/robot.toml with one edit (``old`` must be there), in tmp_path."""
    assert old in TALOS_TOML, old
    path = tmp_path / "robot.toml"
    path.write_text(TALOS_TOML.replace(old, new, count))
    return path


TARGETS_START = TALOS_TOML.index("# Common-skeleton joint -> robot frame")


@pytest.mark.parametrize("old, new, message", [
    # each of these was a ValueError / TypeError / IndexError traceback (exit 1)
    ("angle_band = 0.8", 'angle_band = "x"', "[safety] angle_band must be a number, not 'x'"),
    ("leg_left_4_joint = 0.60", 'leg_left_4_joint = "bent"',
     "[default_posture] leg_left_4_joint must be a number, not 'bent'"),
    ("position_weight = 300.0", 'position_weight = "heavy"',
     "[[retarget.targets]] left_ankle position_weight must be a number or [x, y, z]"),
    ('urdf = "talos_data/robots/talos_reduced.urdf"', "urdf = 5",
     "[robot] urdf must be a string (in quotes), not 5"),
    ("xyz = [-0.02, 0.0, -0.271]", "xyz = [-0.02, 0.0]",
     "[[extra_frames]] hip_centre xyz must be three numbers [x, y, z]"),
    (TALOS_TOML[TARGETS_START:], "", "has no [[retarget.targets]]"),
    # accepted, then MuJoCo crashed building the sole boxes in render
    ("x_min = -0.112", "x_min = 0.3", "[sole] x_min (0.3) must be below x_max (0.1)"),
    ("y_min = -0.065", "y_min = 0.065", "[sole] y_min (0.065) must be below y_max"),
    ("x_min = -0.112", 'x_min = "-0.112"', "[sole] x_min must be a number"),
    # accepted silently
    ('root_link = "base_link"', 'root_link = "nolink"',
     "[robot] root_link 'nolink' is not the root link of the URDF, which is 'base_link'"),
    ("height_m = 1.75", "height_m = -1.75", "[robot] height_m must be above 0, not -1.75"),
    ("height_m = 1.75", 'height_m = "tall"', "[robot] height_m must be a number, not 'tall'"),
    ("height_m = 1.75", "height_m = nan", "[robot] height_m must be a number, not nan"),
    ("leg_left_4_joint = 0.60", "leg_left_4_joint = 60.0",
     "[default_posture] leg_left_4_joint = 60 rad is outside its URDF range"),
    ("angle_band = 0.8", "angle_band = 2.0", "[safety] angle_band must be a fraction in (0, 1]"),
    ("speed_fraction = 0.65", "speed_fraction = true", "[safety] speed_fraction must be a number"),
    ('leg_chain = ["leg_left_3_link"', 'leg_chain = ["nolink"',
     "[retarget] leg_chain: robot talos has no frame 'nolink'"),
    ('link = "leg_left_3_link"', 'link = "nolink"',
     "[[capsules]] left_thigh link: robot talos has no frame 'nolink'"),
    ("radius = 0.095", "radius = 0", "[[capsules]] left_thigh radius must be above 0"),
    ("orientation_weight = 100.0", "orientation_weight = -1.0",
     "[[retarget.targets]] left_ankle orientation_weight must be 0 or more"),
    # found only once a capture was retargeted ("the capture has no track for left_paw")
    ('joint = "left_ankle"', 'joint = "left_paw"',
     "[[retarget.targets]] #1 joint 'left_paw' is not a joint of the common skeleton"),
    ('kind = "foot"', 'kind = "paw"', "[[retarget.targets]] left_ankle kind must be one of"),
])
def test_a_wrong_robot_toml_is_said_at_load_with_the_file_and_the_key(old, new, message,
                                                                       tmp_path):
    path = _edited(tmp_path, old, new)
    with pytest.raises(StylemotionError) as info:
        load_robot(str(path))
    assert str(info.value).startswith(f"{path}: "), str(info.value)
    assert message in str(info.value), str(info.value)


def test_a_file_that_is_not_a_urdf_is_said(tmp_path):
    bogus = tmp_path / "bogus.urdf"
    bogus.write_text("HIERARCHY\nROOT Hips\n")
    path = _edited(tmp_path, '"talos_data/robots/talos_reduced.urdf"', f'"{bogus}"')
    with pytest.raises(StylemotionError, match=r"\[robot\] urdf: .*bogus.urdf is not a URDF"):
        load_robot(str(path))
    path = _edited(tmp_path, "talos_reduced.urdf", "nope.urdf")
    with pytest.raises(StylemotionError, match=r"\[robot\] urdf: .*nope.urdf is not a file"):
        load_robot(str(path))


def test_the_built_in_robots_and_an_unedited_copy_still_load(tmp_path):
    for name in ("talos", "g1"):
        assert load_robot(name).name == name
    assert load_robot(str(_edited(tmp_path, "height_m = 1.75", "height_m = 1.75"))).n_joints == \
        load_robot("talos").n_joints


def test_a_wrong_override_is_said_as_the_overrides(tmp_path):
    with pytest.raises(StylemotionError, match=re.escape(
            "(with the project's overrides): [safety] angle_band must be a number")):
        load_robot("talos", {"safety": {"angle_band": "wide"}})


@pytest.mark.parametrize("command", ["retarget", "render"])
def test_the_cli_says_it_in_one_line_and_writes_nothing(command, tmp_path, capsys):
    import numpy as np

    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.cli import main
    from stylemotion.export import write_csv
    from stylemotion.motion import RobotMotion
    from stylemotion.samples import folk_dance

    bad = _edited(tmp_path, "x_min = -0.112", "x_min = 0.3")
    if command == "retarget":
        source = save_bvh(folk_dance(bpm=120, cycles=1, seed=4).capture, tmp_path / "d.bvh")
        argv = ["retarget", str(source), "-o", str(tmp_path / "out.csv")]
    else:
        talos = load_robot("talos")
        n = 10
        source = write_csv(RobotMotion(
            rate_hz=120.0, base_pos=np.tile([0, 0, 1.0], (n, 1)),
            base_quat=np.tile([1.0, 0, 0, 0], (n, 1)), joint_names=talos.joint_names,
            q=np.tile(talos.default_q, (n, 1))), tmp_path / "m.csv")
        argv = ["render", str(source), "-o", str(tmp_path / "out.png"), "--size", "64x48"]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv + ["--robot", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "[sole] x_min (0.3) must be below" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_batch_takes_the_robots_the_other_commands_take(tmp_path):
    # batch refused a folder holding a robot.toml and an upper-case built-in name
    import shutil
    from stylemotion.batch import _check_robots
    from stylemotion.robot.config import ROBOTS_DIR
    folder = tmp_path / "my_g1"
    folder.mkdir()
    shutil.copy(ROBOTS_DIR / "g1" / "robot.toml", folder / "robot.toml")
    _check_robots(["TALOS", "g1", str(folder), str(folder / "robot.toml")])
    with pytest.raises(StylemotionError, match="unknown robot 'nao'"):
        _check_robots(["talos", "nao"])
