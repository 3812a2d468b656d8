"""The robot preview: MuJoCo offscreen frames of the generated motion in a QLabel.

One render thread owns the one stylemotion.sim.render.Renderer (its GL context) for
the whole session; the UI thread only posts "draw time t" requests (the newest wins,
stale ones are dropped) and shows the images that come back, so neither a slow
software-GL frame nor building a robot's scene ever stalls the UI."""
from __future__ import annotations

import math
import threading
import time

import numpy as np
from PySide6.QtCore import QObject, QPoint, QSize, Qt, QTimer, Signal
from PySide6.QtGui import QImage, QKeySequence, QPixmap
from PySide6.QtWidgets import (QCheckBox, QHBoxLayout, QLabel, QSizePolicy, QSlider,
                               QToolButton, QVBoxLayout, QWidget)

RENDER_SIZE = (480, 360)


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
    frame = Signal(object, float, int)       # image (H, W, 3) uint8, time, serial
    ready = Signal(str)                      # robot name whose scene is loaded
    failed = Signal(str)


class RenderService:
    """The render thread. ``set_robot`` / ``set_motion`` / ``request`` return at once."""

    def __init__(self, size=RENDER_SIZE):
        self.size = size
        self.bridge = _Bridge()
        self._cond = threading.Condition()
        self._robot = None          # pending robot model
        self._motion = None         # pending (serial, motion)
        self._request = None        # pending (time_s, camera tuple, serial)
        self._stop = False
        self.serial = 0
        self.robot_name = None
        self.frames_rendered = 0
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
        with self._cond:
            self.serial += 1
            self._motion = (self.serial, motion)
            self._cond.notify()
            return self.serial

    def request(self, time_s: float, camera: Camera) -> None:
        with self._cond:
            self._request = (float(time_s), camera.as_tuple(), self.serial)
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout=5)

    # -- the thread -----------------------------------------------------------------
    def _loop(self):
        import mujoco

        renderer = model = qpos = zmp = None
        motion_rate = 120.0
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        shown_serial = 0
        held_motion = None
        while True:
            with self._cond:
                while not (self._stop or self._robot is not None or self._motion is not None
                           or self._request is not None):
                    self._cond.wait()
                if self._stop:
                    break
                robot, self._robot = self._robot, None
                pending_motion, self._motion = self._motion, None
                request = self._request
                if robot is None and pending_motion is None:
                    self._request = None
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
                    qpos = None
                    self.bridge.ready.emit(robot.name)
                if pending_motion is None and held_motion is not None and model is not None:
                    pending_motion, held_motion = held_motion, None
                if pending_motion is not None and model is not None:
                    from stylemotion.sim.scene import qpos_from_motion
                    shown_serial, motion = pending_motion
                    qpos = qpos_from_motion(model, motion) if motion is not None else None
                    zmp = motion.metadata.get("zmp") if motion is not None else None
                    zmp = None if zmp is None else np.asarray(zmp)[:, :2]
                    motion_rate = motion.rate_hz if motion is not None else 120.0
                elif pending_motion is not None:
                    held_motion = pending_motion   # no scene yet: show it once there is one
                if request is None or renderer is None:
                    continue
                with self._cond:
                    if self._request is request:
                        self._request = None
                t, (az, el, dist, height), _serial = request
                started = time.perf_counter()
                if qpos is not None:
                    i = int(np.clip(round(t * motion_rate), 0, len(qpos) - 1))
                    q = qpos[i]
                    base = q[:3]
                    point = None if zmp is None else zmp[i]
                else:
                    q, base, point = None, renderer.data.qpos[:3], None
                camera.lookat[:] = (base[0], base[1], height)
                camera.azimuth, camera.elevation, camera.distance = az, el, dist
                image = renderer.frame(q, zmp=point, support=qpos is not None)
                self.render_s = time.perf_counter() - started
                self.frames_rendered += 1
                self.bridge.frame.emit(image, t, shown_serial)
            except Exception as error:      # GL missing, robot scene failing: say it
                self.bridge.failed.emit(str(error))
        if renderer is not None:
            renderer.close()


class _ImageLabel(QLabel):
    """Shows the frame; drag to orbit, wheel to zoom."""

    orbited = Signal(float, float)
    zoomed = Signal(float)

    def __init__(self):
        super().__init__()
        self.setAlignment(Qt.AlignCenter)
        self.setMinimumSize(QSize(240, 180))
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)
        self.setStyleSheet("background: #202428; color: #c8c8c8;")
        self._last: QPoint | None = None
        self.source = QPixmap()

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

    def set_image(self, pixmap: QPixmap):
        self.source = pixmap
        self._rescale()

    def resizeEvent(self, event):
        super().resizeEvent(event)
        self._rescale()

    def _rescale(self):
        if not self.source.isNull():
            self.setPixmap(self.source.scaled(self.size(), Qt.KeepAspectRatio,
                                              Qt.SmoothTransformation))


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
        self.service.request(self.time_s, self.camera)

    def set_draft(self, serial: int | None) -> None:
        """Frames of render serial ``serial`` are a draft (None: no draft is pending;
        the badge goes when the next real frame arrives)."""
        self.draft_serial = -1 if serial is None else int(serial)

    def redraw(self) -> None:
        self.service.request(self.time_s, self.camera)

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

    def _frame(self, image, time_s, serial):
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
        h, w, _ = image.shape
        qimage = QImage(image.data, w, h, 3 * w, QImage.Format_RGB888).copy()
        self.image.set_image(QPixmap.fromImage(qimage))
