"""Offscreen rendering of robot motions: stills (PNG) and videos (MP4, GIF, WebM, ...).

Headless: MuJoCo picks its GL back-end from MUJOCO_GL when it is first imported.
``ensure_gl_backend()`` sets a default (EGL, or OSMesa where libEGL is missing) if
nobody chose one; it only has an effect before ``mujoco`` is imported, so the CLI
calls it first thing and tests set the variable in tests/conftest.py.

One ``Renderer`` keeps one ``mujoco.Renderer`` (one GL context and framebuffer) alive
for all the frames it draws: the app renders many frames, and creating a context per
frame costs more than drawing one.

Overlays (drawn as decorative geoms in the mjvScene, never part of the physics):
the ZMP (a red disc on the floor) and the support polygon (the convex hull of the
sole corners of the feet that touch the floor, as a green outline).
"""
from __future__ import annotations

import os
from pathlib import Path


from stylemotion.sim.gl import ensure_gl_backend  # noqa: E402

ensure_gl_backend()

import mujoco  # noqa: E402  (after the GL back-end is chosen)
import numpy as np  # noqa: E402

from stylemotion.errors import Cancelled, StylemotionError  # noqa: E402
from stylemotion.motion import RobotMotion  # noqa: E402
from stylemotion.sim.scene import (MAX_RENDER_SIZE, SOLE_GEOMS, qpos_from_motion,  # noqa: E402
                                   scene)

CONTACT_HEIGHT_M = 0.005   # a sole this close to the floor counts as supporting
ZMP_RGBA = (0.9, 0.1, 0.1, 1.0)
POLYGON_RGBA = (0.1, 0.85, 0.2, 1.0)
VIDEO_SUFFIXES = (".mp4", ".gif", ".mkv", ".webm", ".avi", ".mov")


MAX_VIDEO_FPS = 240.0

def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480), with a message a person can act on."""
    try:
        width, height = (int(part) for part in str(text).lower().split("x"))
    except ValueError:
        raise StylemotionError(f"image size must look like 640x480, not {text!r}") from None
    _check_size(width, height)
    return width, height


def _check_size(width: int, height: int) -> None:
    if not (16 <= width <= MAX_RENDER_SIZE[0] and 16 <= height <= MAX_RENDER_SIZE[1]):
        raise StylemotionError(
            f"image size {width}x{height} is outside 16x16 .. "
            f"{MAX_RENDER_SIZE[0]}x{MAX_RENDER_SIZE[1]}")


def support_polygon(model: mujoco.MjModel, data: mujoco.MjData,
                    contact_height_m: float = CONTACT_HEIGHT_M) -> np.ndarray:
    """(K, 2) counter-clockwise convex hull of the sole corners lying on the floor.

    Uses the sole boxes of the scene after kinematics; empty (0, 2) when no sole
    touches (both feet in the air)."""
    from scipy.spatial import ConvexHull, QhullError

    points = []
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    for name in SOLE_GEOMS.values():
        gid = model.geom(name).id
        rot = data.geom_xmat[gid].reshape(3, 3)
        corners = data.geom_xpos[gid] + (signs * model.geom_size[gid]) @ rot.T
        # The box is thinner than the threshold's complement: a flat sole on the
        # floor contributes its 4 bottom corners, a lifted one none.
        points.extend(corners[corners[:, 2] < contact_height_m, :2])
    if len(points) < 3:
        return np.asarray(points, float).reshape(-1, 2)
    points = np.asarray(points)
    try:
        hull = ConvexHull(points)
    except QhullError:        # degenerate (collinear corners: a foot on its edge)
        return points
    return points[hull.vertices]


class Renderer:
    """Draws frames of one robot's scene; reuse it for every frame of a session.

    ``model`` is a scene from :func:`stylemotion.sim.scene`; ``camera`` is "track"
    (follows the robot), "front" (fixed, looking at the robot from +x) or a camera id.
    ``shadows`` turns on shadows and the floor reflection (slower; for stills).
    """

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480,
                 camera: str | int = "track", shadows: bool = False):
        _check_size(width, height)
        self.model = model
        self.data = mujoco.MjData(model)
        self.width, self.height = int(width), int(height)
        self.camera = camera
        self.option = mujoco.MjvOption()
        self.show_robot = True
        # Shadows and the floor reflection cost 3-5x the frame time in software GL.
        self.shadows = bool(shadows)
        # The offscreen framebuffer is allocated from model.vis.global_; one of exactly
        # the image size (not the scene's 1920x1080 maximum) costs less to clear each
        # frame (~2 ms of ~25 ms at 640x480 on llvmpipe). The model is left as it was.
        buffer = model.vis.global_
        saved = buffer.offwidth, buffer.offheight
        buffer.offwidth, buffer.offheight = self.width, self.height
        try:
            self._renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as error:  # no GL context: say what to install
            raise StylemotionError(
                f"cannot open an offscreen OpenGL context with MUJOCO_GL="
                f"{os.environ.get('MUJOCO_GL')}: {error}. Install Mesa's EGL "
                "(Debian: libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1) or OSMesa "
                "(libosmesa6) and set MUJOCO_GL=egl or osmesa") from error
        finally:
            buffer.offwidth, buffer.offheight = saved
        key = model.key("default").id
        mujoco.mj_resetDataKeyframe(model, self.data, key)

    def close(self) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass

    def frame(self, qpos: np.ndarray | None = None, *, zmp: np.ndarray | None = None,
              support: bool | np.ndarray = False) -> np.ndarray:
        """(H, W, 3) uint8 image of the robot at ``qpos`` (default: current data).

        ``zmp``: (2,) floor point to mark. ``support``: True draws the support polygon
        computed from the soles on the floor, an (K, 2) array draws that polygon."""
        if qpos is not None:
            self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)   # the tracking camera follows the CoM
        mujoco.mj_camlight(self.model, self.data)
        self.option.geomgroup[1] = 1 if self.show_robot else 0
        self._renderer.update_scene(self.data, camera=self.camera, scene_option=self.option)
        scn = self._renderer.scene
        scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.shadows
        if support is not False and support is not None:
            polygon = support_polygon(self.model, self.data) if support is True else np.asarray(support)
            _draw_polygon(scn, polygon)
        if zmp is not None and np.all(np.isfinite(zmp)):
            _draw_zmp(scn, np.asarray(zmp, float))
        return self._renderer.render()      # a new array per call: no copy needed

    def motion_frames(self, motion: RobotMotion, times=None, *, zmp: np.ndarray | None = None,
                      support: bool = False):
        """Yield one image per time in ``times`` (seconds; default: every frame).

        Poses between frames are the nearest frame's (the motion is at 120 Hz; a
        30 fps video never needs in-between poses). ``zmp`` (F, 2) per motion frame."""
        qpos = qpos_from_motion(self.model, motion)
        if times is None:
            indices = np.arange(motion.n_frames)
        else:
            indices = frame_indices(motion, times)
        for index in indices:
            yield self.frame(qpos[index], zmp=None if zmp is None else zmp[index],
                             support=support)


def frame_indices(motion: RobotMotion, times) -> np.ndarray:
    times = np.atleast_1d(np.asarray(times, float))
    if not np.all(np.isfinite(times)) or np.any(times < -1e-9) \
            or np.any(times > motion.duration_s + 1e-9):
        raise StylemotionError(
            f"time outside the motion: it lasts {motion.duration_s:.3f} s (0 .. "
            f"{motion.duration_s:.3f})")
    return np.clip(np.rint(times * motion.rate_hz).astype(int), 0, motion.n_frames - 1)


def _draw_zmp(scn: mujoco.MjvScene, point: np.ndarray) -> None:
    if scn.ngeom >= scn.maxgeom:
        return
    geom = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CYLINDER, np.array([0.025, 0.002, 0.0]),
                        np.array([point[0], point[1], 0.003]), np.eye(3).ravel(),
                        np.array(ZMP_RGBA, np.float32))
    scn.ngeom += 1


def _draw_polygon(scn: mujoco.MjvScene, polygon: np.ndarray) -> None:
    if len(polygon) < 2:
        return
    closed = np.vstack([polygon, polygon[:1]])
    for a, b in zip(closed[:-1], closed[1:]):
        if scn.ngeom >= scn.maxgeom:
            return
        geom = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                            np.eye(3).ravel(), np.array(POLYGON_RGBA, np.float32))
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.006,
                             np.array([a[0], a[1], 0.004]), np.array([b[0], b[1], 0.004]))
        scn.ngeom += 1


# ------------------------------------------------------------------ one-call helpers


def render_still(motion: RobotMotion, robot, path, time_s: float = 0.0, *,
                 size: tuple[int, int] = (640, 480), camera: str = "track",
                 fixed_base: bool = False, show_zmp: bool = False,
                 show_support: bool = False, shadows: bool = True) -> Path:
    """Write a PNG of ``motion`` at ``time_s``."""
    import imageio.v3 as iio

    from stylemotion.export.atomic import atomic_write

    model = scene(robot, fixed_base=fixed_base)
    zmp = _planned_zmp(motion, robot) if show_zmp else None
    with Renderer(model, *size, camera=camera, shadows=shadows) as renderer:
        image = next(renderer.motion_frames(motion, [time_s], zmp=zmp, support=show_support))
    path = Path(path)
    with atomic_write(path, "wb") as handle:
        handle.write(iio.imwrite("<bytes>", image, extension=".png"))
    return path


# The encoder each container takes (the WebM muxer refuses H.264: libx264 into .webm
# ended in a BrokenPipeError traceback). imageio-ffmpeg's bundled ffmpeg has libvpx-vp9.
_VIDEO_CODECS = {".webm": "libvpx-vp9"}


def check_video_options(path, fps: float, size: tuple[int, int]) -> Path:
    """StylemotionError for a video name, --fps or size render_video would refuse:
    checked before any rendering (the CLI renders a video, then a still)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise StylemotionError(f"a video file must end in one of {', '.join(VIDEO_SUFFIXES)}",
                               path=path)
    # a video player shows at most a few hundred frames per second (--fps 1e9 asked for
    # 10 GB of frame times; NaN failed in numpy)
    if not 0 < fps <= MAX_VIDEO_FPS:
        raise StylemotionError(f"frames per second must be between 0 and {MAX_VIDEO_FPS:g}, "
                               f"not {fps}")
    width, height = size
    if suffix != ".gif" and (width % 2 or height % 2):
        raise StylemotionError(f"video sizes must be even for {suffix} (H.264 / VP9), not "
                               f"{width}x{height}")
    return path


def _writer_kwargs(suffix: str, fps: float) -> dict:
    if suffix == ".gif":
        return {"duration": 1000.0 / fps, "loop": 0}
    codec = _VIDEO_CODECS.get(suffix, "libx264")
    kwargs = {"fps": fps, "codec": codec, "macro_block_size": 1, "ffmpeg_log_level": "error",
              "pixelformat": "yuv420p"}
    if codec == "libx264":
        kwargs["quality"] = 7
    else:
        # constant quality (imageio's quality maps to -qscale, which VP9 ignores); the
        # real-time preset keeps encoding faster than rendering in software GL
        kwargs.update(quality=None, output_params=["-crf", "32", "-b:v", "0",
                                                   "-deadline", "realtime", "-cpu-used", "8"])
    return kwargs


def render_video(motion: RobotMotion, robot, path, *, fps: float = 30.0,
                 start_s: float = 0.0, end_s: float | None = None,
                 size: tuple[int, int] = (640, 480), camera: str = "track",
                 fixed_base: bool = False, show_zmp: bool = False, show_support: bool = False,
                 shadows: bool = False, progress=None) -> Path:
    """Write a video of ``motion`` from ``start_s`` to ``end_s`` (default: the end) at
    ``fps`` frames per second: GIF, WebM (VP9) or MP4/MKV/AVI/MOV (H.264), encoded by
    imageio-ffmpeg into a temporary file renamed over ``path`` when it is complete (an
    encoder failure is a StylemotionError and leaves no file).

    ``progress(done, total)`` is called after each frame; returning False cancels."""
    import imageio.v2 as imageio

    path = check_video_options(path, fps, size)
    suffix = path.suffix.lower()
    end_s = motion.duration_s if end_s is None else float(end_s)
    if end_s < start_s:
        raise StylemotionError(f"the video ends ({end_s} s) before it starts ({start_s} s)")
    times = np.arange(start_s, end_s + 1e-9, 1.0 / fps)
    from stylemotion.export.atomic import writable_path
    path = writable_path(path)
    model = scene(robot, fixed_base=fixed_base)
    zmp = _planned_zmp(motion, robot) if show_zmp else None
    width, height = size
    tmp = path.with_name(f".{path.name}.part{suffix}")
    kwargs = _writer_kwargs(suffix, fps)
    encoder = f"ffmpeg {kwargs['codec']}" if "codec" in kwargs else "Pillow GIF"
    try:
        with Renderer(model, width, height, camera=camera, shadows=shadows) as renderer:
            try:
                with imageio.get_writer(tmp, **kwargs) as writer:
                    for done, image in enumerate(renderer.motion_frames(
                            motion, times, zmp=zmp, support=show_support), start=1):
                        writer.append_data(image)
                        if progress is not None and progress(done, len(times)) is False:
                            raise Cancelled("rendering cancelled")
                if "codec" in kwargs:
                    _check_encoded(tmp, len(times))
            except (StylemotionError, Cancelled, KeyboardInterrupt):
                raise
            except (OSError, RuntimeError, ValueError) as error:
                # ffmpeg refused the stream (an encoder the container does not take, a
                # full disk): its own words, not a traceback
                text = str(error)
                detail = " ".join(text.split("FFMPEG COMMAND")[0].split())
                said = text.split("FFMPEG STDERR OUTPUT:")[1:]
                if said and said[0].strip():
                    detail += " (" + said[0].strip().splitlines()[-1].strip() + ")"
                raise StylemotionError(
                    f"the video encoder ({encoder}) failed: "
                    f"{detail[:300]}; nothing was written", path=path) from None
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _check_encoded(path, frames: int) -> None:
    """RuntimeError unless ``path`` is a video of ``frames`` frames. imageio's ffmpeg
    writer does not look at ffmpeg's exit status: where every frame fits in the pipe
    before ffmpeg gives up (a slow start on a busy machine), a refused stream leaves a
    262-byte stub and no error, which would be moved into place as the video."""
    import imageio_ffmpeg
    try:
        written, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    except (RuntimeError, OSError, ValueError) as error:
        raise RuntimeError(f"what it wrote is not a video ({' '.join(str(error).split())[:120]})")
    if written != frames:
        raise RuntimeError(f"it wrote {written} of {frames} frames")


def _planned_zmp(motion: RobotMotion, robot) -> np.ndarray:
    from stylemotion.balance import zmp_from_motion
    return zmp_from_motion(motion, robot)
