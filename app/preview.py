"""The robot preview: MuJoCo offscreen frames of the generated motion in a QLabel.

One render thread owns the one stylemotion.sim.render.Renderer (its GL context) for
the whole session; the UI thread only posts "draw time t" requests (the newest wins,
stale ones are dropped) and shows the images that come back, so neither a slow
software-GL frame nor building a robot's scene ever stalls the UI. The thread also
scales each frame to the widget's size and pixel format (the UI thread only copies it
to the screen), and can draw a motion ahead (``prepare``: a finished generation while
it travels to the UI thread, so its first frame is ready when it is shown)."""
from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
from PySide6.QtCore import QObject, QPoint, QRectF, QSize, QSizeF, Qt, Signal
from PySide6.QtGui import QImage, QPainter
from PySide6.QtWidgets import (QCheckBox, QHBoxLayout, QLabel, QSizePolicy, QSlider,
                               QToolButton, QVBoxLayout, QWidget)

RENDER_SIZE = (480, 360)
# Mesa's software rasteriser (llvmpipe) draws in the render thread alone instead of in
# one extra thread per core: a frame then takes a few ms longer, but never leaves the
# UI thread a smaller share of a busy two-core machine while both are at work on the
# same edit. (Read when the first GL context opens; no effect on a GPU driver.)
os.environ.setdefault("LP_NUM_THREADS", "0")


class Camera:
    """An orbit camera around the robot (MuJoCo free camera, following the base)."""

    def __init__(self, azimuth=160.0, elevation=-12.0, distance=3.6, height=0.8):
        self.azimuth, self.elevation, self.distance, self.height = azimuth, elevation, distance, height

    def orbit(self, d_azimuth: float, d_elevation: float) -> None:
        self.azimuth = (self.azimuth + d_azimuth) % 360.0
        self.elevation = float(np.clip(self.elevation + d_elevation, -89.0, 89.0))

    def zoom(self, factor: float) -> None:
        self.distance = float(np.clip(self.distance * factor, 0.5, 30.0))

    def as_tuple(self):
        return (self.azimuth, self.elevation, self.distance, self.height)


class _Bridge(QObject):
    # the frame (H, W, 3) uint8, it scaled for the screen (QImage), time, serial
    frame = Signal(object, object, float, int)
    ready = Signal(str)                      # robot name whose scene is loaded
    failed = Signal(str)


def display_image(image: np.ndarray, size) -> QImage:
    """``image`` scaled to fit ``size`` (w, h device pixels; None: as it is), in the
    backing store's own pixel format so showing it is a plain copy. Any thread: the
    render thread makes it, the UI thread only paints it."""
    h, w, _ = image.shape
    qimage = QImage(image.data, w, h, 3 * w, QImage.Format_RGB888)
    if size is not None and size[0] > 0 and size[1] > 0 and (w, h) != tuple(size):
        qimage = qimage.scaled(QSize(int(size[0]), int(size[1])), Qt.KeepAspectRatio,
                               Qt.SmoothTransformation)
    return qimage.convertToFormat(QImage.Format_RGB32)     # a copy: owns its pixels


class _Shown:
    """A motion ready to draw: its MuJoCo qpos per frame, ZMP points and rate."""

    def __init__(self, model, motion):
        from stylemotion.sim.scene import qpos_from_motion
        if callable(motion):        # made here (a draft is re-timed in this thread)
            motion = motion()
        self.motion = motion
        self.qpos = qpos_from_motion(model, motion) if motion is not None else None
        zmp = motion.metadata.get("zmp") if motion is not None else None
        self.zmp = None if zmp is None else np.asarray(zmp)[:, :2]
        self.rate = motion.rate_hz if motion is not None else 120.0

    def index(self, t: float) -> int | None:
        if self.qpos is None:
            return None
        return int(np.clip(round(t * self.rate), 0, len(self.qpos) - 1))


class RenderService:
    """The render thread. ``set_robot`` / ``set_motion`` / ``request`` / ``prepare``
    return at once. Frames come scaled to the size asked for (``request(size=)``), so
    the UI thread never scales an image."""

    def __init__(self, size=RENDER_SIZE):
        self.size = size
        self.bridge = _Bridge()
        self._cond = threading.Condition()
        self._robot = None          # pending robot model
        self._motion = None         # pending (serial, motion)
        self._request = None        # pending (time_s, camera tuple, serial, screen size)
        self._prepare = None        # pending (motion, time_s, robot name)
        self._view = ((160.0, -12.0, 3.6, 0.8), None)    # last camera tuple, screen size
        self._stop = False
        self.serial = 0
        self.robot_name = None
        self.frames_rendered = 0
        self.frames_prepared = 0    # frames drawn ahead by ``prepare`` and then shown
        self.render_s = 0.0
        self._thread = threading.Thread(target=self._loop, name="stylemotion-render",
                                        daemon=True)
        self._thread.start()

    # -- UI thread --------------------------------------------------------------
    def set_robot(self, robot) -> None:
        with self._cond:
            self._robot = robot
            self._cond.notify()

    def set_motion(self, motion) -> int:
        """Show ``motion`` (a RobotMotion, a function the render thread calls for one,
        or None); returns the serial its frames will carry."""
        with self._cond:
            if self._prepare is not None and self._prepare[0] is not motion:
                self._prepare = None          # drawing ahead a motion that is not coming
            self.serial += 1
            self._motion = (self.serial, motion)
            self._cond.notify()
            return self.serial

    def request(self, time_s: float, camera: Camera, size=None) -> None:
        """Draw the shown motion at ``time_s`` (the newest request wins), scaled to
        ``size`` (w, h device pixels)."""
        with self._cond:
            size = None if size is None else (int(size[0]), int(size[1]))
            self._view = (camera.as_tuple(), size)
            self._request = (float(time_s), camera.as_tuple(), self.serial, size)
            self._cond.notify()

    # -- any thread ---------------------------------------------------------------
    def prepare(self, motion, time_s: float, robot_name: str | None = None) -> None:
        """Draw ``motion`` at ``time_s`` ahead, with the last request's camera and
        size, while nothing else is pending: a motion about to be shown (a finished
        generation on its way to the UI thread) then shows without waiting for a
        render. Skipped when the scene is of another robot."""
        with self._cond:
            self._prepare = (motion, float(time_s), robot_name)
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout=5)

    # -- the thread -----------------------------------------------------------------
    def _loop(self):
        import mujoco

        renderer = model = None
        shown = None                # _Shown of the current motion
        prepared = None             # (_Shown, frame key, image, display image)
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        shown_serial = 0
        held_motion = None

        def draw(target: _Shown | None, t, view):
            (az, el, dist, height), size = view
            started = time.perf_counter()
            i = None if target is None else target.index(t)
            if i is not None:
                q = target.qpos[i]
                base = q[:3]
                point = None if target.zmp is None else target.zmp[i]
            else:
                q, base, point = None, renderer.data.qpos[:3], None
            camera.lookat[:] = (base[0], base[1], height)
            camera.azimuth, camera.elevation, camera.distance = az, el, dist
            image = renderer.frame(q, zmp=point, support=i is not None)
            display = display_image(image, size)
            self.render_s = time.perf_counter() - started
            return (i, view), image, display

        while True:
            with self._cond:
                while not (self._stop or self._robot is not None or self._motion is not None
                           or self._request is not None or self._prepare is not None):
                    self._cond.wait()
                if self._stop:
                    break
                robot, self._robot = self._robot, None
                pending_motion, self._motion = self._motion, None
                request = self._request
                if robot is None and pending_motion is None:
                    self._request = None
                ahead = None
                if request is None and robot is None and pending_motion is None:
                    ahead, self._prepare = self._prepare, None
                view = self._view
            try:
                if robot is not None:
                    from stylemotion.sim.render import Renderer
                    from stylemotion.sim.scene import scene
                    if renderer is not None:
                        renderer.close()
                        renderer = None
                    model = scene(robot)
                    renderer = Renderer(model, *self.size, camera=camera)
                    self.robot_name = robot.name
                    shown = prepared = None
                    self.bridge.ready.emit(robot.name)
                if pending_motion is None and held_motion is not None and model is not None:
                    pending_motion, held_motion = held_motion, None
                if pending_motion is not None and model is not None:
                    shown_serial, motion = pending_motion
                    if prepared is not None and motion is not None and prepared[0].motion is motion:
                        shown = prepared[0]
                    else:
                        shown = _Shown(model, motion)
                        prepared = None
                elif pending_motion is not None:
                    held_motion = pending_motion   # no scene yet: show it once there is one
                if ahead is not None and renderer is not None:
                    motion, t, name = ahead
                    if name is None or name == self.robot_name:
                        target = _Shown(model, motion)
                        prepared = (target, *draw(target, t, view))
                    continue
                if request is None or renderer is None:
                    continue
                with self._cond:
                    if self._request is request:
                        self._request = None
                t, cam, _serial, size = request
                key = (None if shown is None else shown.index(t), (cam, size))
                if prepared is not None and prepared[0] is shown and prepared[1] == key:
                    _key, image, display = prepared[1:]
                    self.frames_prepared += 1
                else:
                    _key, image, display = draw(shown, t, (cam, size))
                self.frames_rendered += 1
                self.bridge.frame.emit(image, display, t, shown_serial)
            except Exception as error:      # GL missing, robot scene failing: say it
                self.bridge.failed.emit(str(error))
        if renderer is not None:
            renderer.close()


class _ImageLabel(QLabel):
    """Shows the frame (a QImage the render thread scaled to this widget's size, drawn
    as it is: no scaling and no layout pass on the UI thread); drag to orbit, wheel to
    zoom. Its text shows while there is no frame."""

    orbited = Signal(float, float)
    zoomed = Signal(float)
    resized = Signal()

    def __init__(self):
        super().__init__()
        self.setAlignment(Qt.AlignCenter)
        self.setMinimumSize(QSize(240, 180))
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)
        self.setStyleSheet("background: #202428; color: #c8c8c8;")
        self._last: QPoint | None = None
        self.frame: QImage | None = None

    def target_size(self) -> tuple[int, int]:
        """The frame size that fills this widget, in device pixels."""
        ratio = self.devicePixelRatioF()
        return (max(int(self.width() * ratio), 1), max(int(self.height() * ratio), 1))

    def mousePressEvent(self, event):
        self._last = event.position().toPoint()

    def mouseMoveEvent(self, event):
        if self._last is None:
            return
        pos = event.position().toPoint()
        d = pos - self._last
        self._last = pos
        self.orbited.emit(-0.4 * d.x(), -0.3 * d.y())

    def mouseReleaseEvent(self, event):
        self._last = None

    def wheelEvent(self, event):
        steps = event.angleDelta().y() / 120.0
        self.zoomed.emit(math.pow(0.9, steps))

    def set_image(self, image: QImage):
        if self.frame is None and self.text():
            self.setText("")
        self.frame = image
        self.update()

    def resizeEvent(self, event):
        super().resizeEvent(event)
        self.resized.emit()          # a frame of the new size is asked for

    def paintEvent(self, event):
        super().paintEvent(event)    # the background (and the text, if any)
        if self.frame is None or self.frame.isNull():
            return
        painter = QPainter(self)
        ratio = self.devicePixelRatioF()
        size = QSizeF(self.frame.width() / ratio, self.frame.height() / ratio)
        if size.width() > self.width() + 0.5 or size.height() > self.height() + 0.5:
            # an older frame bigger than the widget (shrunk): fit it until the new one
            size.scale(QSizeF(self.size()), Qt.KeepAspectRatio)
        x = int((self.width() - size.width()) / 2)
        y = int((self.height() - size.height()) / 2)
        painter.drawImage(QRectF(x, y, size.width(), size.height()), self.frame)
        painter.end()


class PreviewWidget(QWidget):
    """Image, transport (play/pause, scrub, loop) and an orbit camera.

    The cursor (seconds of the generated motion) lives in the main window; this widget
    asks for it to change (``seek``) and shows the frame the render thread sends."""

    seek = Signal(float)
    play_toggled = Signal(bool)

    def __init__(self, service: RenderService, parent=None):
        super().__init__(parent)
        self.service = service
        self.camera = Camera()
        self.duration_s = 0.0
        self.time_s = 0.0
        self.last_image: np.ndarray | None = None
        self.last_image_time: float | None = None
        self.frames_shown = 0
        self.shown_serial = -1
        self.image = _ImageLabel()
        self.image.setText("no motion yet")
        # Drafts (a tempo edit's motion re-timed, not yet computed) say so on the frame.
        self.draft_serial = -1
        self.showing_draft = False
        self.draft_badge = QLabel("DRAFT: re-timed only, computing the new motion…",
                                  self.image)
        self.draft_badge.setStyleSheet("background: rgba(235, 165, 0, 220); color: #101010;"
                                       " padding: 3px 6px; font-weight: bold;")
        self.draft_badge.move(6, 6)
        self.draft_badge.adjustSize()
        self.draft_badge.hide()
        self.play = QToolButton()
        self.play.setText("Play")
        self.play.setCheckable(True)
        self.play.setToolTip("Play / pause (Space)")
        self.slider = QSlider(Qt.Horizontal)
        self.slider.setRange(0, 0)
        self.time_label = QLabel("0.00 / 0.00 s")
        self.loop = QCheckBox("Loop range")
        self.loop.setToolTip("Loop the range shown on the timeline (drag its edges there)")
        row = QHBoxLayout()
        row.addWidget(self.play)
        row.addWidget(self.slider, 1)
        row.addWidget(self.time_label)
        row.addWidget(self.loop)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(2, 2, 2, 2)
        layout.addWidget(self.image, 1)
        layout.addLayout(row)
        self.slider.valueChanged.connect(self._scrubbed)
        self.play.toggled.connect(self._toggled)
        self.image.orbited.connect(self._orbit)
        self.image.zoomed.connect(self._zoom)
        self.image.resized.connect(self._resized)
        service.bridge.frame.connect(self._frame)

    # -- from the window ------------------------------------------------------------
    def set_duration(self, duration_s: float) -> None:
        self.duration_s = float(duration_s)
        self.slider.blockSignals(True)
        self.slider.setRange(0, int(round(self.duration_s * 1000)))
        self.slider.blockSignals(False)

    def show_time(self, time_s: float) -> None:
        """The cursor moved: update the transport and ask for that frame."""
        self.time_s = float(time_s)
        self.slider.blockSignals(True)
        self.slider.setValue(int(round(self.time_s * 1000)))
        self.slider.blockSignals(False)
        self.time_label.setText(f"{self.time_s:.2f} / {self.duration_s:.2f} s")
        self.redraw()

    def set_draft(self, serial: int | None) -> None:
        """Frames of render serial ``serial`` are a draft (None: no draft is pending;
        the badge goes when the next real frame arrives)."""
        self.draft_serial = -1 if serial is None else int(serial)

    def redraw(self) -> None:
        self.service.request(self.time_s, self.camera, self.image.target_size())

    # -- internals --------------------------------------------------------------------
    def _scrubbed(self, value: int):
        self.seek.emit(value / 1000.0)

    def _toggled(self, on: bool):
        self.play.setText("Pause" if on else "Play")
        self.play_toggled.emit(on)

    def _orbit(self, d_az, d_el):
        self.camera.orbit(d_az, d_el)
        self.redraw()

    def _zoom(self, factor):
        self.camera.zoom(factor)
        self.redraw()

    def _resized(self):
        if self.last_image is not None:
            self.redraw()

    def _frame(self, image, display, time_s, serial):
        if serial != self.service.serial:
            return              # a frame of a motion that has been replaced
        self.last_image = image
        self.last_image_time = time_s
        self.shown_serial = serial
        self.frames_shown += 1
        draft = serial == self.draft_serial
        if draft != self.showing_draft:
            self.showing_draft = draft
            self.draft_badge.setVisible(draft)
        self.image.set_image(display)
