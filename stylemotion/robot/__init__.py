"""Robots: model (pinocchio), safety limits, capsules, from robots/<name>/robot.toml."""
from stylemotion.robot.capsules import Capsule
from stylemotion.robot.config import available_robots, package_dir, robot_data_dir
from stylemotion.robot.model import RobotModel, load_robot

__all__ = ["Capsule", "RobotModel", "available_robots", "load_robot", "package_dir",
           "robot_data_dir"]
