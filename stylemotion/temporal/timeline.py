"""Keypose-anchored time: the tempo warp and the lower-body timeline (§D Phase 1, 3a).

Keyposes are the anchors: keypose k of the source lands at its source time / s (a
tempo map gives each keypose-to-keypose segment its own s). Between anchors time is
linear, so every task time is "divided by s" inside its group (Fig. 3.13).

The lower-body timeline is the alternation STAND, STEP, STAND, ..., STEP, STAND. A group
is the part of it between two adjacent anchors; its durations always sum to the
anchors' distance, so re-timing inside a group never moves a keypose. A STAND that
holds an anchor is split there: its two halves are the last STAND of one group and the
first of the next (half MNSI each, §D Phase 1). A STEP that straddles an anchor keeps
its timing (L-1: STEP timing near a keypose is kept).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stylemotion import defaults
from stylemotion.errors import StylemotionError


# A STEP overlapping one that keeps its timing keeps its own (LowerTimeline); False:
# re-timed in the group before (the behaviour before, kept for the retry tests)
OVERLAPS_KEEP_TIMING = True
TEMPO_RANGE = defaults.TEMPO_RANGE   # ratios to the source tempo a plan is made for


def check_tempo(s) -> float:
    """``s`` as a tempo ratio inside TEMPO_RANGE, else StylemotionError."""
    lo, hi = TEMPO_RANGE
    if not (lo <= s <= hi) or not np.isfinite(s):
        raise StylemotionError(f"tempo {s} is outside {lo:g} .. {hi:g} (a ratio to the source "
                               "tempo: 1.0 keeps it, 2.0 is twice as fast)")
    return float(s)


def segment_tempi(n_keyposes: int, tempo) -> np.ndarray:
    """Tempo of each of the n_keyposes + 1 segments (before the first keypose, between
    keyposes, after the last). ``tempo``: a float or [(first_keypose_index, s), ...]."""
    if np.isscalar(tempo):
        entries = [(0, float(tempo))]
    else:
        try:
            entries = sorted((int(k), float(s)) for k, s in tempo)
        except (TypeError, ValueError):
            raise StylemotionError("a tempo map is a list of (first keypose index, tempo) "
                                   "pairs") from None
        if not entries:
            raise StylemotionError("the tempo map is empty")
    for _, s in entries:
        check_tempo(s)
    out = np.empty(n_keyposes + 1)
    for seg in range(n_keyposes + 1):
        first_kp = seg - 1          # segment seg starts at keypose seg - 1
        s = entries[0][1]
        for k, v in entries:
            if k <= max(first_kp, 0):
                s = v
        out[seg] = s
    return out


@dataclass
class TimeWarp:
    """Piecewise-linear map between source and output time through the anchors."""
    src: np.ndarray        # anchor times in the source: 0, keyposes..., duration
    out: np.ndarray        # the same anchors in the output
    tempi: np.ndarray      # per segment

    @classmethod
    def build(cls, keyposes_s, duration_s: float, tempo) -> "TimeWarp":
        kp = np.asarray([k for k in np.sort(np.asarray(keyposes_s, float))
                         if 0.0 < k < duration_s])
        src = np.concatenate([[0.0], kp, [duration_s]])
        tempi = segment_tempi(len(kp), tempo)
        out = np.concatenate([[0.0], np.cumsum(np.diff(src) / tempi)])
        return cls(src=src, out=out, tempi=tempi)

    @property
    def duration_out(self) -> float:
        return float(self.out[-1])

    @property
    def keyposes_out(self) -> np.ndarray:
        return self.out[1:-1]

    def to_out(self, t_src):
        return np.interp(t_src, self.src, self.out)

    def to_src(self, t_out):
        return np.interp(t_out, self.out, self.src)

    def rate(self, t_out) -> np.ndarray:
        """d source / d output = the segment's tempo."""
        seg = np.clip(np.searchsorted(self.out, t_out, side="right") - 1, 0, len(self.tempi) - 1)
        return self.tempi[seg]

    def segment_of(self, t_out) -> np.ndarray:
        return np.clip(np.searchsorted(self.out, t_out, side="right") - 1, 0,
                       len(self.tempi) - 1)


@dataclass
class Piece:
    kind: str          # "stand" | "step"
    task: int          # step index (for steps) or -1
    duration: float
    minimum: float


class LowerTimeline:
    """Step times as groups of pieces between anchors (see the module doc)."""

    def __init__(self, step_times: list[tuple[float, float]], anchors: np.ndarray,
                 mnsi: float = defaults.MNSI_S, min_step: float = defaults.MIN_STEP_S):
        self.anchors = np.asarray(anchors, float)
        self.mnsi = mnsi
        self.min_step = min_step
        self.times = [list(t) for t in step_times]     # per step [t0, tf], output time
        self.fixed = set()
        for j, (a, b) in enumerate(self.times):
            if np.any((self.anchors > a + 1e-9) & (self.anchors < b - 1e-9)):
                self.fixed.add(j)
        # A STEP that overlaps a fixed one (the other foot's, lifted before it landed)
        # keeps its timing too: it lies in no group, and a group ending at the fixed
        # STEP's start re-timed the one before it past its start (the same foot's
        # STEPs overlapping, its landing cut 20 ms short at 0.13 m/s: a knee reversing
        # in one frame on a turn on steps).
        grown = OVERLAPS_KEEP_TIMING
        while grown:
            grown = False
            for j, (a, b) in enumerate(self.times):
                if j not in self.fixed and any(
                        a < self.times[k][1] - 1e-9 and b > self.times[k][0] + 1e-9
                        for k in self.fixed):
                    self.fixed.add(j)
                    grown = True
        self._build_groups()

    def _build_groups(self):
        """groups: list of (start, end, [Piece]) between consecutive anchors or fixed
        steps; durations sum to end - start."""
        events = []      # boundaries that cannot move: anchors and fixed steps' ends
        for a in self.anchors:
            if not any(self.times[j][0] < a < self.times[j][1] for j in self.fixed):
                events.append((float(a), "anchor"))
        for j in self.fixed:
            events.append((self.times[j][0], "fixed_start"))
            events.append((self.times[j][1], "fixed_end"))
        events.sort()
        self.groups = []
        for (ta, ka), (tb, kb) in zip(events[:-1], events[1:]):
            if ka == "fixed_start":     # the inside of a fixed step
                continue
            inside = [j for j, (a, b) in enumerate(self.times)
                      if j not in self.fixed and a >= ta - 1e-9 and b <= tb + 1e-9]
            inside.sort(key=lambda j: self.times[j][0])
            pieces = []
            cursor = ta
            for idx, j in enumerate(inside):
                a, b = self.times[j]
                first = idx == 0 and ka == "anchor"
                pieces.append(Piece("stand", -1, max(a - cursor, 0.0),
                                    0.5 * self.mnsi if first else self.mnsi))
                pieces.append(Piece("step", j, b - a, min(self.min_step, b - a)))
                cursor = b
            last_half = kb == "anchor"
            if not inside:
                pieces.append(Piece("stand", -1, tb - ta, 0.0))
            else:
                pieces.append(Piece("stand", -1, max(tb - cursor, 0.0),
                                    0.5 * self.mnsi if last_half else self.mnsi))
            self.groups.append([ta, tb, pieces])

    def _write_back(self):
        for ta, tb, pieces in self.groups:
            total = sum(p.duration for p in pieces)
            if total > 0:   # rounding: the anchors stay exact
                scale = (tb - ta) / total
                for p in pieces:
                    p.duration *= scale
            t = ta
            for p in pieces:
                if p.kind == "step":
                    self.times[p.task] = [t, t + p.duration]
                t += p.duration

    def group_of(self, step: int):
        for g in self.groups:
            if any(p.kind == "step" and p.task == step for p in g[2]):
                return g
        return None

    # ------------------------------------------------------------- Phase 1
    def enforce_mnsi(self) -> list[dict]:
        """Lengthen STANDs shorter than MNSI (half at group ends) by moving the ends
        of the adjacent STEPs. Returns the modifications."""
        mods = []
        for ta, tb, pieces in self.groups:
            for i, p in enumerate(pieces):
                if p.kind != "stand" or p.duration >= p.minimum - 1e-12:
                    continue
                need = p.minimum - p.duration
                neighbours = [pieces[k] for k in (i - 1, i + 1)
                              if 0 <= k < len(pieces) and pieces[k].kind == "step"]
                got = _take(neighbours, need)
                if got < need - 1e-9:   # the rest from any piece with slack
                    got += _take([q for q in pieces if q is not p], need - got)
                p.duration += got
                mods.append({"task": "STAND before " + (f"STEP {pieces[i + 1].task + 1}"
                                                        if i + 1 < len(pieces) else "keypose"),
                             "phase": "1", "what": "STAND lengthened to MNSI",
                             "by": round(got, 4)})
        self._write_back()
        return mods

    # ------------------------------------------------------------- Phase 3a
    def lengthen(self, step: int, excess: float, E_of: dict, margin: float,
                 floors: dict | None = None) -> float:
        """Phase 3a for one faulty STEP with velocity excess ``excess``: lengthen it by
        shortening the following STAND to its minimum, then by taking time from pieces
        of the group with allowance (STANDs above their minimum, STEPs whose own excess
        ratio leaves room, none below its ``floors`` entry, seconds). Returns the
        factor the STEP's duration grew by."""
        g = self.group_of(step)
        if g is None:
            return 1.0
        pieces = g[2]
        i = next(k for k, p in enumerate(pieces) if p.kind == "step" and p.task == step)
        p = pieces[i]
        need = p.duration * (excess / margin - 1.0)
        if need <= 0:
            return 1.0
        got = 0.0
        if i + 1 < len(pieces):
            got += _take([pieces[i + 1]], need)
        if got < need - 1e-9:
            donors = []
            for q in pieces:
                if q is p or q.kind == "stand":
                    if q is not p:
                        donors.append(q)
                    continue
                e = E_of.get(q.task, 1.0)
                allowance = q.duration * (1.0 - e / margin)
                floor = max(q.minimum, (floors or {}).get(q.task, 0.0),
                            q.duration - allowance)
                if q.duration - floor > 1e-4:
                    donors.append(Piece("step", q.task, q.duration, floor))
                    donors[-1].ref = q
            got += _take(donors, need - got)
            for d in donors:
                if hasattr(d, "ref"):
                    d.ref.duration = d.duration
        old = p.duration
        p.duration += got
        self._write_back()
        return p.duration / old if old > 0 else 1.0


def _take(pieces: list[Piece], need: float) -> float:
    """Shorten pieces (in proportion to their slack above their minimum) by up to
    ``need`` in total; returns what was taken."""
    slack = np.array([max(p.duration - p.minimum, 0.0) for p in pieces])
    total = slack.sum()
    if total <= 0 or need <= 0:
        return 0.0
    take = min(need, total)
    for p, s in zip(pieces, slack):
        p.duration -= take * s / total
    return take
