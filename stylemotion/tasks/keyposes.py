"""Keyposes: the brief stops that carry a dance's meaning (THESIS-NOTES §B, [SNI04]).

Detection as Shiratori et al.: a keypose is a frame where the whole-body speed is
locally minimal at (near) a music beat and the body has nearly stopped.

Whole-body speed, as used here: the mean, over the upper-body joints and the pelvis, of
each joint's speed (m/s), the upper-body joints taken relative to the pelvis (so a step
that carries the whole body does not hide an arm stop) and the pelvis in the world (so
travelling is movement), from positions smoothed with a short Gaussian. The legs are
left out: the thesis' keyposes are upper-body tasks, and feet often still settle while
the arms hold a pose.

Beats come from the user (tempo and offset, or a beat list: stylemotion.beats) or, when
neither is given, from the motion itself (``stylemotion.beats.from_motion``).

Keyposes are editable data. ``Keypose(time_s, source, locked)``: source "detected" or
"manual"; a locked keypose survives re-detection. The edit functions return new lists
(the document's undo stack keeps the old ones).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from stylemotion.errors import StylemotionError
from stylemotion.skeleton import UPPER_BODY

try:  # one definition of Keypose: the project document's, when it exists
    from stylemotion.project import Keypose  # type: ignore[attr-defined]
except Exception:  # noqa: BLE001 - project module absent or without Keypose
    @dataclass
    class Keypose:
        """One keypose: its time in the source capture (s), where it came from, and
        whether re-detection may move or drop it."""
        time_s: float
        source: str = "detected"      # "detected" | "manual"
        locked: bool = False

        def to_dict(self) -> dict:
            return {"time_s": round(float(self.time_s), 6), "source": self.source,
                    "locked": bool(self.locked)}


@dataclass
class KeyposeParams:
    smooth_sigma_s: float = 0.025      # Gaussian on positions before speeds
    window_beats: float = 0.15         # a minimum this close to a beat (in beats) counts
    stop_fraction: float = 0.35        # speed at the minimum below this x local mean speed
    local_window_beats: float = 1.0    # the local mean speed is over +- this many beats
    min_prominence_fraction: float = 0.1   # of the local mean speed
    refine_sigma_s: float = 0.01       # the time is refined on a less smoothed speed ...
    refine_window_beats: float = 0.03  # ... by a parabola over this window (>= 2 frames)


def keypose_to_dict(k) -> dict:
    return {"time_s": round(float(k.time_s), 6), "source": k.source, "locked": bool(k.locked)}


def body_speed(capture, sigma_s: float = 0.025, joints=None) -> np.ndarray:
    """(F,) whole-body speed (m/s): see the module doc."""
    rate = capture.rate_hz
    names = capture.joint_names
    joints = tuple(joints) if joints is not None else tuple(j for j in UPPER_BODY if j in names)
    pos = capture.positions
    if sigma_s > 0:
        pos = gaussian_filter1d(pos, sigma_s * rate, axis=0, mode="nearest")
    pelvis = pos[:, names.index("pelvis")]
    rel = pos[:, [names.index(j) for j in joints]] - pelvis[:, None, :]
    v_rel = np.linalg.norm(np.gradient(rel, axis=0), axis=2) * rate
    v_pel = np.linalg.norm(np.gradient(pelvis, axis=0), axis=1) * rate
    return (v_rel.sum(axis=1) + v_pel) / (len(joints) + 1)


def resolve_beats(beats, capture=None, speed=None):
    """A Beats object from: a Beats object, a sequence of beat times, a (bpm, offset_s)
    pair, a path to a beat list, or None (estimate from the motion)."""
    from stylemotion import beats as beats_mod
    if beats is None:
        if speed is None:
            speed = body_speed(capture)
        try:
            return beats_mod.from_motion(speed, capture.rate_hz)
        except StylemotionError as error:
            return assumed_beats(speed, capture.rate_hz, str(error))
    if hasattr(beats, "times_s"):
        return beats
    if isinstance(beats, tuple) and len(beats) == 2 and np.isscalar(beats[0]):
        duration = capture.duration_s if capture is not None else None
        return beats_mod.from_tempo(float(beats[0]), float(beats[1]), duration)
    return beats_mod.from_list(beats)


ASSUMED_BPM = 100.0


def assumed_beats(speed: np.ndarray, rate_hz: float, reason: str):
    """Beats for a motion whose own tempo cannot be found (a clip shorter than three
    slow beats, a motion without stops): a grid at ASSUMED_BPM through its deepest
    stop, so keyposes can still be found on the motion's stops; a clip shorter than
    one such beat gets its two ends. ``metadata["assumed"]`` says why, for reports."""
    from stylemotion import beats as beats_mod
    speed = np.asarray(speed, float)
    duration = (len(speed) - 1) / rate_hz
    period = 60.0 / ASSUMED_BPM
    finite = np.isfinite(speed)
    deepest = float(np.argmin(np.where(finite, speed, np.inf))) / rate_hz if finite.any() \
        else 0.0
    times = deepest % period + np.arange(0.0, duration + period, period)
    times = times[times <= duration + 1e-9]
    if len(times) < 2:
        # its two ends, when they are as far apart as the slowest-but-one beat a dance
        # follows; shorter, no beat grid means anything (12 frames once met the beat
        # check's "654.5 BPM ... are the times in seconds?", about beats nobody gave)
        times = np.array([0.0, max(duration, 1.0 / rate_hz)])
        if 60.0 / times[1] > beats_mod.MAX_BPM:
            raise StylemotionError(
                f"the capture is {duration:.3g} s long ({len(speed)} frames): too short to "
                f"find its tempo or keyposes in (a beat at {beats_mod.MAX_BPM:g} BPM, the "
                f"fastest a dance follows, lasts {60.0 / beats_mod.MAX_BPM:.2g} s); record "
                "or export a longer take")
    note = (f"{reason.rstrip('.')}: keyposes found on an assumed {ASSUMED_BPM:g} BPM grid "
            "through the motion's deepest stop (give the tempo or a beat list for real work)")
    return beats_mod.Beats(times, "motion", metadata={"assumed": note,
                                                      "assumed_bpm": ASSUMED_BPM})


def beat_times(beats) -> np.ndarray:
    return np.asarray(getattr(beats, "times_s", beats), float)


def tempo_bpm(beats) -> float:
    """Tempo from the median beat interval (the Beats object's own figure if it has one)."""
    bpm = getattr(beats, "tempo_bpm", None)
    if bpm is not None and not callable(bpm):
        return float(bpm)
    t = beat_times(beats)
    if len(t) < 2:
        raise StylemotionError("at least two beats are needed to know the tempo")
    return float(60.0 / np.median(np.diff(t)))


def detect_keyposes(capture, beats, params: KeyposeParams | None = None,
                    speed: np.ndarray | None = None, fine_speed: np.ndarray | None = None
                    ) -> list:
    """Detected keyposes (sorted, source "detected", unlocked) of a capture on beats.

    The stop is found on the smoothed speed (robust to jitter); its time is then the
    vertex of a parabola fitted to a less smoothed speed over a few frames, since
    heavier smoothing pulls the minimum of an asymmetric stop (slow arrival, fast
    departure) towards the slower side."""
    p = params or KeyposeParams()
    rate = capture.rate_hz
    if speed is None:
        speed = body_speed(capture, p.smooth_sigma_s)
    if fine_speed is None:
        fine_speed = body_speed(capture, p.refine_sigma_s)
    t_beats = beat_times(beats)
    t_beats = t_beats[(t_beats >= 0) & (t_beats <= capture.duration_s)]
    if len(t_beats) < 2:
        return []
    periods = np.diff(t_beats)
    # local beat period at each beat (beats may drift); the last uses the previous one
    local_period = np.concatenate([periods, periods[-1:]])
    minima, _ = find_peaks(-speed)
    if len(minima) == 0:
        return []
    out = []
    for tb, period in zip(t_beats, local_period):
        half = p.window_beats * period
        cand = minima[np.abs(minima / rate - tb) <= half + 0.5 / rate]
        held = len(cand) == 0
        if held:
            # A held pose (a bow's bottom, a tableau) is a long stop whose jitter puts
            # its local minima anywhere in the hold, maybe none near the beat: a beat
            # whose whole window is a stop (tested below) has its keypose at the
            # window's slowest frame (not a local minimum: no parabola to refine it on).
            a = max(0, int(np.ceil((tb - half) * rate)))
            b = min(len(speed) - 1, int(np.floor((tb + half) * rate)))
            if a > b:
                continue
            cand = np.array([a + int(np.argmin(speed[a:b + 1]))])
        k = int(cand[np.argmin(speed[cand])])
        lw = int(round(p.local_window_beats * period * rate))
        lo, hi = max(0, k - lw), min(len(speed), k + lw + 1)
        local_mean = float(np.mean(speed[lo:hi]))
        if local_mean <= 0:
            continue
        # a brief stop: much slower than its surroundings, and a real dip
        if speed[k] > p.stop_fraction * local_mean:
            continue
        if held and speed[a:b + 1].max() > p.stop_fraction * local_mean:
            continue
        if max(speed[lo:k + 1].max(), 0) - speed[k] < p.min_prominence_fraction * local_mean:
            continue
        if speed[k:hi].max() - speed[k] < p.min_prominence_fraction * local_mean:
            continue
        if out and out[-1][0] == k:
            continue
        w = 0 if held else max(2, int(round(p.refine_window_beats * period * rate)))
        out.append((k, w))
    times = sorted({_parabola_vertex(fine_speed, k, w) / rate for k, w in out})
    return [Keypose(time_s=t, source="detected", locked=False) for t in times]


def _parabola_vertex(y: np.ndarray, k: int, w: int) -> float:
    """Sub-frame minimum near frame k: vertex of a least-squares parabola over +-w."""
    lo, hi = max(0, k - w), min(len(y), k + w + 1)
    if hi - lo < 3:
        return float(k)
    x = np.arange(lo, hi) - k
    c2, c1, _ = np.polyfit(x, y[lo:hi], 2)
    return float(k + (np.clip(-c1 / (2 * c2), -w, w) if c2 > 0 else 0.0))


# ------------------------------------------------- re-detection (editing: stylemotion.project)

def _sorted(ks):
    return sorted(ks, key=lambda k: k.time_s)


def merge_detection(existing, detected, min_gap_s: float = 0.05):
    """Re-detection that respects the user's work: locked and manual keyposes stay; the
    unlocked detected ones are replaced by the new detection, except where a kept one
    already sits within min_gap_s."""
    kept = [k for k in existing if k.locked or k.source == "manual"]
    new = [k for k in detected if all(abs(k.time_s - c.time_s) > min_gap_s for c in kept)]
    return _sorted(kept + new)


def match_times(found, truth, tolerance_s: float) -> tuple[int, float, float]:
    """Greedy one-to-one matching of two sorted time lists within a tolerance.
    Returns (matches, precision, recall)."""
    found = np.sort(np.asarray(found, float))
    truth = np.sort(np.asarray(truth, float))
    used = np.zeros(len(truth), bool)
    m = 0
    for t in found:
        if len(truth) == 0:
            break
        d = np.abs(truth - t)
        d[used] = np.inf
        j = int(np.argmin(d))
        if d[j] <= tolerance_s:
            used[j] = True
            m += 1
    precision = m / len(found) if len(found) else (1.0 if len(truth) == 0 else 0.0)
    recall = m / len(truth) if len(truth) else 1.0
    return m, precision, recall
