"""The timeline (pyqtgraph): beat grid, keypose markers, task bars per body-part track
for the source and the generated motion, speed/angle ratios with their bounds, the ZMP
margin and the cursor. Times on the x axis are seconds of the generated motion (the
performance); the source's tasks and keyposes are drawn at their new times through
the keypose-anchored tempo warp (stylemotion.temporal.TimeWarp)."""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QFont, QFontMetrics, QPainter, QPixmap
from PySide6.QtWidgets import QGraphicsItem

pg.setConfigOptions(antialias=False, foreground="#d0d0d0", background="#1c1f22")

TRACKS = [("source", "arms"), ("source", "waist"), ("source", "legs"),
          ("robot", "arms"), ("robot", "waist"), ("robot", "legs")]
MARKER_COLOURS = {"detected": (255, 140, 0), "manual": (255, 60, 200), "locked": (235, 40, 40)}
PART_COLOURS = {"legs": (70, 150, 255), "waist": (255, 195, 40), "arms": (90, 210, 120)}
CURSOR_COLOUR = (255, 255, 255)
BAR_COLOURS = {"STAND": (95, 120, 100), "STEP L": (60, 110, 200), "STEP R": (130, 80, 190),
               "AIR": (200, 60, 60), "SQUAT": (190, 140, 40), "phrase": (70, 90, 110)}


def _bar_colour(label: str):
    for key, colour in BAR_COLOURS.items():
        if label.startswith(key):
            return colour
    return (110, 110, 110)


class _TaskBars(pg.GraphicsObject):
    """One owner's task bars and their labels in one item, drawn in one paint call in
    device pixels. Ten BarGraphItems and a hundred TextItems cost ~15 ms a repaint
    (each maps its own transform and pen in Python), which every edit, every cursor
    move and every generation paid; this costs ~1 ms. A label is drawn where it fits
    in its bar on screen (zoom in for the others), from a pixmap per distinct text."""

    HEIGHT = 0.7

    def __init__(self, font: QFont):
        super().__init__()
        self.font = font
        self.metrics = QFontMetrics(font)
        self.text_pen = pg.mkPen((235, 235, 235))
        self.edge_pen = pg.mkPen((25, 28, 30), width=1)
        self.bars = np.zeros((0, 3))          # (start s, end s, row)
        self.labels: list[str] = []
        self.brushes: list = []               # (brush, indices of its bars)
        self.bounds = QRectF()
        self._pixmaps: dict = {}
        self._widths: dict = {}               # label text -> its width in pixels
        self._text_widths = np.zeros(0)
        self._text_height = self.metrics.height()

    def set_bars(self, bars) -> None:
        """``bars``: [(start s, end s, row, label, colour rgb)]."""
        self.prepareGeometryChange()
        self.bars = np.array([b[:3] for b in bars], float).reshape(-1, 3)
        self.labels = [b[3] for b in bars]
        widths = self._widths
        for text in self.labels:
            if text not in widths:
                widths[text] = self.metrics.horizontalAdvance(text)
        self._text_widths = np.array([widths[t] for t in self.labels], float).reshape(-1)
        colours: dict = {}
        for k, b in enumerate(bars):
            colours.setdefault(tuple(b[4]), []).append(k)
        self.brushes = [(pg.mkBrush(*c), np.array(ks)) for c, ks in colours.items()]
        if len(self.bars):
            a, b = self.bars[:, 0].min(), self.bars[:, 1].max()
            lo, hi = self.bars[:, 2].min() - 0.5, self.bars[:, 2].max() + 0.5
            self.bounds = QRectF(a, lo, max(b - a, 1e-6), hi - lo)
        else:
            self.bounds = QRectF()
        self.update()

    def boundingRect(self):
        return self.bounds

    def _pixmap(self, text: str) -> QPixmap:
        pixmap = self._pixmaps.get(text)
        if pixmap is None:
            pixmap = QPixmap(max(self.metrics.horizontalAdvance(text), 1), self._text_height)
            pixmap.fill(Qt.transparent)
            p = QPainter(pixmap)
            p.setFont(self.font)
            p.setPen(self.text_pen)
            p.drawText(0, self.metrics.ascent(), text)
            p.end()
            self._pixmaps[text] = pixmap
        return pixmap

    def paint(self, painter, *_):
        if not len(self.bars):
            return
        t = painter.transform()           # view -> device: scale and shift only
        x0 = t.m11() * self.bars[:, 0] + t.dx()
        x1 = t.m11() * self.bars[:, 1] + t.dx()
        yc = t.m22() * self.bars[:, 2] + t.dy()
        half = abs(t.m22()) * self.HEIGHT / 2
        width = painter.device().width() if painter.device() is not None else 1e9
        visible = (x1 >= 0) & (x0 <= width)
        painter.save()
        painter.resetTransform()
        painter.setPen(self.edge_pen)
        for brush, ks in self.brushes:
            ks = ks[visible[ks]]
            if not len(ks):
                continue
            painter.setBrush(brush)
            painter.drawRects([QRectF(x0[k], yc[k] - half, max(x1[k] - x0[k], 1.0), 2 * half)
                               for k in ks])
        # labels that fit their bar, blitted from one cached pixmap per distinct text
        top = yc - self._text_height / 2
        for k in np.flatnonzero(visible & (x1 - x0 - 4 >= self._text_widths)):
            painter.drawPixmap(QPointF(x0[k] + 2, top[k]), self._pixmap(self.labels[k]))
        painter.restore()


class TimelineWidget(pg.GraphicsLayoutWidget):
    cursorMoved = Signal(float)
    keyposeMoved = Signal(int, float)      # index, new output time (s)
    keyposeSelected = Signal(int)
    loopChanged = Signal(float, float)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.snap = False
        self.is_draft = False
        self._view = None                  # the ViewData the tracks show
        self.beats_out = np.zeros(0)
        self.downbeats_out = np.zeros(0)
        self.duration_s = 0.0
        self.markers: list[pg.InfiniteLine] = []
        self._marker_times: list[float] = []
        self._task_bars: dict = {}         # "source" | "robot" -> _TaskBars
        self._marker_pool: list[pg.InfiniteLine] = []
        self._snapping = False
        self._has_range = False

        self.tracks = self.addPlot(row=0, col=0)
        self.ratios = self.addPlot(row=1, col=0)
        self.zmp = self.addPlot(row=2, col=0)
        self.ci.layout.setRowStretchFactor(0, 5)
        self.ci.layout.setRowStretchFactor(1, 3)
        self.ci.layout.setRowStretchFactor(2, 2)
        for plot in (self.ratios, self.zmp):
            plot.setXLink(self.tracks)
        for plot in (self.tracks, self.ratios, self.zmp):
            plot.setMouseEnabled(x=True, y=False)
            plot.showGrid(x=False, y=True, alpha=0.15)
            plot.getAxis("left").setWidth(92)
            plot.setDownsampling(auto=True, mode="peak")
            plot.setClipToView(True)
            # Ranges are set explicitly: auto-ranging over every bar and label as each is
            # added costs O(n^2) per redraw.
            plot.disableAutoRange()
        self.tracks.hideButtons()
        self.tracks.setYRange(-0.6, len(TRACKS) - 0.4, padding=0)
        self.tracks.getAxis("left").setTicks([[
            (len(TRACKS) - 1 - i, f"{who} {part}") for i, (who, part) in enumerate(TRACKS)]])
        self.tracks.getAxis("bottom").setStyle(showValues=False)
        self.ratios.getAxis("bottom").setStyle(showValues=False)
        self.ratios.setLabel("left", "ratio")
        self.ratios.setYRange(0, 1.05, padding=0)
        self.zmp.setYRange(-5, 15, padding=0)
        self.zmp.setLabel("left", "ZMP margin (cm)")
        self.zmp.setLabel("bottom", "time", units="s")
        self.ratios.addLegend(offset=(-5, -2), labelTextSize="7pt", colCount=6)

        self._beats = pg.PlotCurveItem(pen=pg.mkPen((80, 85, 90), width=1), connect="pairs")
        self._bars = pg.PlotCurveItem(pen=pg.mkPen((150, 155, 160), width=2), connect="pairs")
        self.tracks.addItem(self._beats)
        self.tracks.addItem(self._bars)
        self.loop_region = pg.LinearRegionItem(values=(0, 1), brush=(255, 255, 255, 25))
        self.loop_region.setZValue(-5)
        self.loop_region.hide()
        self.loop_region.sigRegionChangeFinished.connect(
            lambda r: self.loopChanged.emit(*r.getRegion()))
        self.tracks.addItem(self.loop_region)

        cursor_pen = pg.mkPen(CURSOR_COLOUR, width=1)
        self.cursor = pg.InfiniteLine(0, angle=90, movable=True, pen=cursor_pen,
                                      hoverPen=pg.mkPen(CURSOR_COLOUR, width=3))
        self.cursor.setZValue(50)
        self.cursor.sigPositionChanged.connect(lambda line: self.cursorMoved.emit(line.value()))
        self.tracks.addItem(self.cursor)
        self._cursors = [pg.InfiniteLine(0, angle=90, movable=False, pen=cursor_pen)
                         for _ in range(2)]
        self.ratios.addItem(self._cursors[0])
        self.zmp.addItem(self._cursors[1])

        self._curves = {}
        for part, colour in PART_COLOURS.items():
            self._curves[("speed", part)] = self.ratios.plot(
                pen=pg.mkPen(colour, width=1), name=f"{part} speed")
            self._curves[("angle", part)] = self.ratios.plot(
                pen=pg.mkPen(colour, width=1, style=Qt.DashLine), name=f"{part} angle")
        self.speed_bound = pg.InfiniteLine(0.65, angle=0, movable=False,
                                           pen=pg.mkPen((120, 170, 255), width=1, style=Qt.DotLine),
                                           label="speed bound {value:.2f}",
                                           labelOpts={"position": 0.03, "anchors": [(0, 1), (0, 1)], "color": (120, 170, 255)})
        self.angle_bound = pg.InfiniteLine(0.8, angle=0, movable=False,
                                           pen=pg.mkPen((255, 120, 120), width=1, style=Qt.DotLine),
                                           label="angle band {value:.2f}",
                                           labelOpts={"position": 0.18, "anchors": [(0, 1), (0, 1)], "color": (255, 120, 120)})
        self.ratios.addItem(self.speed_bound)
        self.ratios.addItem(self.angle_bound)
        # Static text is painted from a pixmap cache: a QGraphicsTextItem lays out its
        # document on every repaint otherwise (~0.3 ms each, 30 of them).
        for sample, label in self.ratios.legend.items:
            sample.setCacheMode(QGraphicsItem.DeviceCoordinateCache)
            label.item.setCacheMode(QGraphicsItem.DeviceCoordinateCache)
        self._zmp_curve = self.zmp.plot(pen=pg.mkPen((230, 230, 120), width=1))
        # What changes only with a generation (curves, beats, axes) is painted once into
        # a device pixmap and blitted after: a cursor move or a marker drag repaints
        # over it without re-drawing it, and greying a plot for a draft (its opacity)
        # blends the pixmap instead of re-drawing every path with alpha (~10 ms).
        cached = [self._beats, self._bars, self._zmp_curve.curve,
                  *(c.curve for c in self._curves.values()),
                  *(p.getAxis(a) for p in (self.tracks, self.ratios, self.zmp)
                    for a in ("left", "bottom"))]
        for item in cached:
            item.setCacheMode(QGraphicsItem.DeviceCoordinateCache)
        self.zmp.addItem(pg.InfiniteLine(0.0, angle=0, movable=False,
                                         pen=pg.mkPen((235, 40, 40), width=1, style=Qt.DashLine)))
        self.scene().sigMouseClicked.connect(self._clicked)

    # -- content ------------------------------------------------------------------------
    def set_view(self, data) -> None:
        """Draw a generation's figures (app.worker.ViewData), or clear them (None)."""
        self.set_view_tracks(data)
        self.set_view_plots(data)

    def set_view_tracks(self, data) -> None:
        """The tracks plot's part of ``set_view`` (beats, task bars, the x range). The
        window draws the two parts in separate event-loop turns: each repaint then
        covers one plot, never the whole timeline at once."""
        self._view = data
        if data is None:
            self._draw_bars("source", [])
            self._draw_bars("robot", [])
            return
        self.duration_s = data.duration_s
        self.set_beats(data.beats_s, data.downbeats_s)
        self._draw_bars("source", data.source_bars)
        self._draw_bars("robot", data.robot_bars)
        # Grown in steps of 10 s, never shrunk: a new limit re-ranges the linked views
        # and regenerates every axis (10-60 ms), and tempo edits change the duration
        # back and forth.
        grown = 10.0 * np.ceil((self.duration_s + 1.0) / 10.0)
        old = getattr(self, "_limits", None)
        limits = (-1.0, grown if old is None else max(old[1], grown))
        if old != limits:
            self._limits = limits
            for plot in (self.tracks, self.ratios, self.zmp):
                plot.setLimits(xMin=limits[0], xMax=limits[1])
        if not self._has_range:
            self.tracks.setXRange(0, self.duration_s, padding=0.01)
            self._has_range = True

    def set_view_plots(self, data) -> None:
        """The ratio and ZMP plots' part of ``set_view``."""
        if data is None:
            for curve in self._curves.values():
                curve.setData([], [])
            self._zmp_curve.setData([], [])
            return
        t = data.times_s
        for (kind, part), curve in self._curves.items():
            values = (data.speed if kind == "speed" else data.angle).get(part)
            curve.setData(t if values is not None else [], values if values is not None else [])
        if np.isfinite(data.speed_bound) and data.speed_bound != self.speed_bound.value():
            self.speed_bound.setValue(data.speed_bound)
        if np.isfinite(data.angle_bound) and data.angle_bound != self.angle_bound.value():
            self.angle_bound.setValue(data.angle_bound)
        if data.zmp_margin_m is not None:
            self.set_zmp(t, data.zmp_margin_m)
        else:
            self._zmp_curve.setData([], [])

    def set_draft(self, on: bool, duration_s: float | None = None,
                  parts=("tracks", "plots"), retime=None) -> None:
        """A draft motion is shown: what belongs to the previous motion is greyed;
        markers and the cursor are in the draft's time. ``retime`` (previous output
        seconds -> the draft's, an array function) moves the previous motion's task
        bars and beats to the draft's timing too (greyed less: the computed motion may
        still step differently); the ratio and ZMP plots stay as they were, greyed.
        ``parts`` limits the change to the tracks or the plots."""
        self.is_draft = bool(on)
        opacity = 0.3 if on else 1.0
        if "tracks" in parts:
            view = self._view
            if on and retime is not None and view is not None:
                def moved(bars):
                    if not bars:
                        return []
                    ends = retime(np.array([(a, b) for _t, _l, a, b in bars], float))
                    return [(t, label, a, b) for (t, label, _a, _b), (a, b) in zip(bars, ends)]
                self._draw_bars("source", moved(view.source_bars))
                self._draw_bars("robot", moved(view.robot_bars))
                self.set_beats(retime(np.asarray(view.beats_s, float)),
                               retime(np.asarray(view.downbeats_s, float)))
                opacity = 0.55
            for item in (*self._task_bars.values(), self._beats, self._bars):
                if item.opacity() != opacity:
                    item.setOpacity(opacity)
        if "plots" in parts:
            for plot in (self.ratios, self.zmp):
                if plot.opacity() != opacity:
                    plot.setOpacity(opacity)
        if on and duration_s is not None:
            self.duration_s = float(duration_s)

    def set_zmp(self, times_s, margin_m) -> None:
        margin = np.asarray(margin_m, float)
        self._zmp_curve.setData(times_s, 100.0 * np.clip(margin, -0.2, 0.2))

    def set_beats(self, beats_s, downbeats_s) -> None:
        self.beats_out = np.asarray(beats_s, float)
        self.downbeats_out = np.asarray(downbeats_s, float)
        top, bottom = len(TRACKS) - 0.4, -0.6

        def pairs(times):
            times = np.asarray(times, float)
            return np.repeat(times, 2), np.tile([bottom, top], len(times))
        self._beats.setData(*pairs(self.beats_out))
        self._bars.setData(*pairs(downbeats_s))

    def _draw_bars(self, who: str, bars) -> None:
        """The owner's bars and labels in its one _TaskBars item, updated in place."""
        rows = {part: len(TRACKS) - 1 - i for i, (w, part) in enumerate(TRACKS) if w == who}
        item = self._task_bars.get(who)
        if item is None:
            font = QFont()
            font.setPointSize(7)
            item = self._task_bars[who] = _TaskBars(font)
            item.setCacheMode(QGraphicsItem.DeviceCoordinateCache)     # as the curves
            item.setZValue(-10)
            self.tracks.addItem(item)
        item.set_bars([(a, b, rows[track], label, _bar_colour(label))
                       for track, label, a, b in bars if track in rows and b > a])

    def set_keyposes(self, keyposes) -> None:
        """``keyposes``: [(output time s, source, locked)] in project order. Markers are
        pooled InfiniteLines updated in place."""
        while len(self._marker_pool) < len(keyposes):
            line = pg.InfiniteLine(0.0, angle=90, movable=True, label="",
                                   labelOpts={"position": 0.97, "movable": False})
            line.setZValue(40)
            line.label.textItem.setCacheMode(QGraphicsItem.DeviceCoordinateCache)
            line.index = len(self._marker_pool)
            line.style = None
            line.sigPositionChanged.connect(self._marker_dragging)
            line.sigPositionChangeFinished.connect(self._marker_dropped)
            line.sigClicked.connect(lambda l, ev: self.keyposeSelected.emit(l.index))
            self.tracks.addItem(line)
            self._marker_pool.append(line)
        self._marker_times = []
        for index, (t, source, locked) in enumerate(keyposes):
            line = self._marker_pool[index]
            style = ("locked" if locked else source)
            if line.style != style:
                colour = MARKER_COLOURS[style]
                line.setPen(pg.mkPen(colour, width=3,
                                     style=Qt.DashLine if locked else Qt.SolidLine))
                line.setHoverPen(pg.mkPen(colour, width=5))
                line.label.setColor(colour)
                line.style = style
            line.setMovable(not locked)
            if line.label.format != str(index + 1):     # re-lays out the label text
                line.label.setFormat(str(index + 1))
            line.blockSignals(True)
            line.setValue(float(t))
            line.blockSignals(False)
            line.setVisible(True)
            self._marker_times.append(float(t))
        for line in self._marker_pool[len(keyposes):]:
            line.setVisible(False)
        self.markers = self._marker_pool[:len(keyposes)]

    def set_cursor(self, time_s: float) -> None:
        self.cursor.blockSignals(True)
        self.cursor.setValue(time_s)
        self.cursor.blockSignals(False)
        for line in self._cursors:
            line.setValue(time_s)

    def set_loop_visible(self, on: bool) -> None:
        if on and not self.loop_region.isVisible():
            lo, hi = self.tracks.viewRange()[0]
            span = hi - lo
            self.loop_region.setRegion((lo + 0.25 * span, lo + 0.75 * span))
        self.loop_region.setVisible(on)
        if on:
            self.loopChanged.emit(*self.loop_region.getRegion())

    # -- helpers for tests and the window ---------------------------------------------
    def marker_scene_pos(self, index: int, y_fraction: float = 0.5):
        """Scene position of keypose marker ``index`` (for simulated mouse drags)."""
        vb = self.tracks.getViewBox()
        (_, _), (y0, y1) = vb.viewRange()
        return vb.mapViewToScene(pg.Point(self.markers[index].value(),
                                          y0 + y_fraction * (y1 - y0)))

    def view_to_scene(self, time_s: float, y_fraction: float = 0.5):
        vb = self.tracks.getViewBox()
        (_, _), (y0, y1) = vb.viewRange()
        return vb.mapViewToScene(pg.Point(time_s, y0 + y_fraction * (y1 - y0)))

    def snapped(self, time_s: float) -> float:
        if self.snap and len(self.beats_out):
            return float(self.beats_out[np.argmin(np.abs(self.beats_out - time_s))])
        return time_s

    # -- events -------------------------------------------------------------------------
    def _marker_dragging(self, line):
        if self._snapping or not self.snap:
            return
        target = self.snapped(line.value())
        if abs(target - line.value()) > 1e-9:
            self._snapping = True
            line.setValue(target)
            self._snapping = False

    def _marker_dropped(self, line):
        index = line.index
        new = self.snapped(float(line.value()))
        if abs(new - self._marker_times[index]) > 1e-6:
            self.keyposeMoved.emit(index, new)

    def _clicked(self, event):
        if event.isAccepted() or event.button() != Qt.LeftButton:
            return
        vb = self.tracks.getViewBox()
        for plot in (self.tracks, self.ratios, self.zmp):
            if plot.getViewBox().sceneBoundingRect().contains(event.scenePos()):
                t = plot.getViewBox().mapSceneToView(event.scenePos()).x()
                self.cursorMoved.emit(float(np.clip(t, 0.0, max(self.duration_s, 0.0))))
                return
        del vb
