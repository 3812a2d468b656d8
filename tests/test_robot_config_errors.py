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
