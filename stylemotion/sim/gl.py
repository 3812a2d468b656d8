"""Choose MuJoCo's headless OpenGL back-end before anything imports mujoco.

MuJoCo reads MUJOCO_GL once, on its first import; without it, it tries GLFW, which
needs a screen. EGL (Mesa) renders on a CPU-only machine; OSMesa where libEGL is
missing. Importing this module does not import mujoco.
"""
from __future__ import annotations

import ctypes.util
import os


def ensure_gl_backend() -> str:
    """Default MUJOCO_GL to egl (osmesa without libEGL) unless already set."""
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    return os.environ["MUJOCO_GL"]
