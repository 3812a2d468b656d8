"""The timeline (pyqtgraph): beat grid, keypose markers, task bars per body-part track
for the source and the generated motion, speed/angle ratios with their bounds, the ZMP
margin and the cursor. Times on the x axis are seconds of the generated motion (the
performance); the source's tasks and keyposes are drawn at their new times through
the keypose-anchored tempo warp (stylemotion.temporal.TimeWarp)."""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor, QFont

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


class TimelineWidget(pg.GraphicsLayoutWidget):
    cursorMoved = Signal(float)
    keyposeMoved = Signal(int, float)      # index, new output time (s)
    keyposeSelected = Signal(int)
    loopChanged = Signal(float, float)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.snap = False
        self.beats_out = np.zeros(0)
        self.duration_s = 0.0
        self.markers: list[pg.InfiniteLine] = []
        self._marker_times: list[float] = []
        self._bar_graphs: dict = {}
        self._marker_pool: list[pg.InfiniteLine] = []
        self._labels: dict = {}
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
        self._zmp_curve = self.zmp.plot(pen=pg.mkPen((230, 230, 120), width=1))
        self.zmp.addItem(pg.InfiniteLine(0.0, angle=0, movable=False,
                                         pen=pg.mkPen((235, 40, 40), width=1, style=Qt.DashLine)))
        self.scene().sigMouseClicked.connect(self._clicked)

    # -- content ------------------------------------------------------------------------
    def set_view(self, data) -> None:
        """Draw a generation's figures (app.worker.ViewData), or clear them (None)."""
        if data is None:
            self._draw_bars("source", [])
            self._draw_bars("robot", [])
            for curve in self._curves.values():
                curve.setData([], [])
            self._zmp_curve.setData([], [])
            return
        self.duration_s = data.duration_s
        self.set_beats(data.beats_s, data.downbeats_s)
        self._draw_bars("source", data.source_bars)
        self._draw_bars("robot", data.robot_bars)
        t = data.times_s
        for (kind, part), curve in self._curves.items():
            values = (data.speed if kind == "speed" else data.angle).get(part)
            curve.setData(t if values is not None else [], values if values is not None else [])
        if np.isfinite(data.speed_bound):
            self.speed_bound.setValue(data.speed_bound)
        if np.isfinite(data.angle_bound):
            self.angle_bound.setValue(data.angle_bound)
        if data.zmp_margin_m is not None:
            self.set_zmp(t, data.zmp_margin_m)
        else:
            self._zmp_curve.setData([], [])
        for plot in (self.tracks, self.ratios, self.zmp):
            plot.setLimits(xMin=-1.0, xMax=self.duration_s + 1.0)
        if not self._has_range:
            self.tracks.setXRange(0, self.duration_s, padding=0.01)
            self._has_range = True

    def set_zmp(self, times_s, margin_m) -> None:
        margin = np.asarray(margin_m, float)
        self._zmp_curve.setData(times_s, 100.0 * np.clip(margin, -0.2, 0.2))

    def set_beats(self, beats_s, downbeats_s) -> None:
        self.beats_out = np.asarray(beats_s, float)
        top, bottom = len(TRACKS) - 0.4, -0.6

        def pairs(times):
            times = np.asarray(times, float)
            return np.repeat(times, 2), np.tile([bottom, top], len(times))
        self._beats.setData(*pairs(self.beats_out))
        self._bars.setData(*pairs(downbeats_s))

    def _draw_bars(self, who: str, bars) -> None:
        """Bars per colour in one BarGraphItem each, labels from a pool of TextItems:
        items are updated in place, never re-created (that stalls the UI)."""
        rows = {part: len(TRACKS) - 1 - i for i, (w, part) in enumerate(TRACKS) if w == who}
        groups: dict = {}
        for track, label, a, b in bars:
            if track not in rows or b <= a:
                continue
            groups.setdefault(_bar_colour(label), []).append((rows[track], a, b, label))
        for (owner, colour), bar in self._bar_graphs.items():
            if owner == who and colour not in groups:
                bar.setOpts(x0=[], y=[], width=[], height=0.7)
        for colour, items in groups.items():
            key = (who, colour)
            opts = dict(x0=np.array([i[1] for i in items], float),
                        y=np.array([i[0] for i in items], float),
                        width=np.array([i[2] - i[1] for i in items], float), height=0.7)
            if key not in self._bar_graphs:
                bar = pg.BarGraphItem(brush=pg.mkBrush(*colour),
                                      pen=pg.mkPen((25, 28, 30), width=1), **opts)
                bar.setZValue(-10)
                self.tracks.addItem(bar)
                self._bar_graphs[key] = bar
            else:
                self._bar_graphs[key].setOpts(**opts)
        labels = [(row, a, label) for items in groups.values() for row, a, b, label in items
                  if b - a >= 0.35]
        pool = self._labels.setdefault(who, [])
        font = QFont()
        font.setPointSize(7)
        while len(pool) < len(labels):
            text = pg.TextItem("", color=(235, 235, 235), anchor=(0, 0.5))
            text.setFont(font)
            text.setZValue(-9)
            self.tracks.addItem(text)
            pool.append(text)
        for text, (row, a, label) in zip(pool, labels):
            if text.textItem.toPlainText() != label:
                text.setText(label)
            text.setPos(a + 0.02, row)
            text.setVisible(True)
        for text in pool[len(labels):]:
            text.setVisible(False)

    def set_keyposes(self, keyposes) -> None:
        """``keyposes``: [(output time s, source, locked)] in project order. Markers are
        pooled InfiniteLines updated in place."""
        while len(self._marker_pool) < len(keyposes):
            line = pg.InfiniteLine(0.0, angle=90, movable=True, label="",
                                   labelOpts={"position": 0.97, "movable": False})
            line.setZValue(40)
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
