"""Foot-floor contact from a capture: foot height and speed, with hysteresis."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import uniform_filter1d


@dataclass(frozen=True)
class ContactSettings:
    """Thresholds on the performer's foot (metres, m/s). A foot lands when both its
    height above its own floor level and its speed are low, and lifts off when either
    grows past the (larger) release threshold."""
    height_on: float = 0.035
    height_off: float = 0.06
    speed_on: float = 0.35
    speed_off: float = 0.7
    min_contact_s: float = 0.05
    min_gap_s: float = 0.04
    floor_percentile: float = 2.0

    def scaled(self, k: float) -> "ContactSettings":
        """The thresholds for a performer ``k`` times an adult's size (lengths and
        speeds; times unchanged): capture.normalise.performer_scale."""
        return replace(self, height_on=self.height_on * k, height_off=self.height_off * k,
                       speed_on=self.speed_on * k, speed_off=self.speed_off * k)


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) inclusive index ranges where ``mask`` is True."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(s), int(e) - 1) for s, e in zip(edges[::2], edges[1::2])]


def floor_levels(ankle: np.ndarray, toe: np.ndarray, settings: ContactSettings):
    """The height of the ankle and of the toe when the foot is on the floor."""
    return (float(np.percentile(ankle[:, 2], settings.floor_percentile)),
            float(np.percentile(toe[:, 2], settings.floor_percentile)))


def detect(ankle: np.ndarray, toe: np.ndarray, rate_hz: float,
           settings: ContactSettings = ContactSettings()) -> np.ndarray:
    """(F,) bool: the foot (ankle and toe joint tracks (F, 3)) is on the floor."""
    ankle_floor, toe_floor = floor_levels(ankle, toe, settings)
    height = np.minimum(ankle[:, 2] - ankle_floor, toe[:, 2] - toe_floor)
    mid = 0.5 * (ankle + toe)
    speed = np.zeros(len(mid))
    if len(mid) > 1:
        speed[1:] = np.linalg.norm(np.diff(mid, axis=0), axis=1) * rate_hz
        speed[0] = speed[1]
    # Smooth over ~50 ms: capture jitter must not toggle the state.
    width = max(1, int(round(0.05 * rate_hz)))
    speed = uniform_filter1d(speed, width, mode="nearest")
    on = (height < settings.height_on) & (speed < settings.speed_on)
    off = (height > settings.height_off) | (speed > settings.speed_off)
    contact = np.zeros(len(mid), dtype=bool)
    state = bool(on[0]) or not off[0]
    for k in range(len(mid)):
        if state and off[k]:
            state = False
        elif not state and on[k]:
            state = True
        contact[k] = state
    # Close short gaps (a flicker inside one stance), then drop short touches.
    for s, e in runs(~contact):
        if 0 < s and e < len(contact) - 1 and (e - s + 1) < settings.min_gap_s * rate_hz:
            contact[s:e + 1] = True
    for s, e in runs(contact):
        if (e - s + 1) < settings.min_contact_s * rate_hz:
            contact[s:e + 1] = False
    return contact


def fill_supported_gaps(left: np.ndarray, right: np.ndarray, pelvis_z: np.ndarray,
                        rate_hz: float, max_gap_s: float = 0.25,
                        flight_accel_mps2: float = -2.5) -> None:
    """Both feet down, in place, through each short gap between one foot's contact and
    the other's in which the pelvis does not fall.

    Why: a heel strike and a toe-off roll the foot on its heel or toe, which height and
    speed of ankle and toe do not show as still, so a walk's double support reads as
    both feet up. A true flight has the pelvis accelerating down at nearly g; over a
    walk's gap it accelerates *up* (+0.6..+2.7 m/s^2 on the Bandai walks; hops in the
    Bandai dance -5..-14). ``left``/``right`` are (F,) bool masks."""
    n = len(left)
    max_len = int(round(max_gap_s * rate_hz))
    padded = np.concatenate([[False], ~left & ~right, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    for a, b in zip(edges[::2].tolist(), edges[1::2].tolist()):   # half-open gap [a, b)
        if a == 0 or b == n or b - a > max_len:
            continue
        before_left, after_left = bool(left[a - 1]), bool(left[b])
        # the same foot again (a hop on it), or both feet at an edge: not a walk's gap
        if before_left == after_left or (left[a - 1] and right[a - 1]) \
                or (left[b] and right[b]):
            continue
        # the pelvis' vertical acceleration: a parabola through the gap and a couple of
        # frames either side, so short gaps still have a fit
        lo, hi = max(0, a - 2), min(n, b + 2)
        t = np.arange(lo, hi) / rate_hz
        accel = 2.0 * np.polyfit(t - t.mean(), pelvis_z[lo:hi], 2)[0]
        if accel >= flight_accel_mps2:
            left[a:b] = True
            right[a:b] = True
