"""The measured centre of pressure of a simulation (MuJoCo contact forces).

The planned ZMP of a motion is ``stylemotion.balance.zmp_from_motion`` (one definition
for every stage: planning, checks, exports and this physics check).
"""
from __future__ import annotations

import mujoco
import numpy as np


MIN_NORMAL_FORCE_N = 1.0   # below this the feet are in the air: no centre of pressure


def centre_of_pressure(model: mujoco.MjModel, data: mujoco.MjData, floor_geom: int
                       ) -> tuple[np.ndarray, float]:
    """((2,), total normal force) of the floor contacts of the current MuJoCo state.

    Tangential forces at floor points have no horizontal moment about a floor point,
    so the centre of pressure is the normal-force-weighted mean of the contact points.
    Needs elliptic cones (the scene's), where a contact's normal force is its first
    efc_force entry. Returns (nan, nan), 0 when nothing presses on the floor."""
    ncon = data.ncon
    if ncon == 0:
        return np.full(2, np.nan), 0.0
    contacts = data.contact
    geoms = contacts.geom[:ncon]
    on_floor = (geoms[:, 0] == floor_geom) | (geoms[:, 1] == floor_geom)
    address = contacts.efc_address[:ncon]
    on_floor &= address >= 0
    if not np.any(on_floor):
        return np.full(2, np.nan), 0.0
    normal = data.efc_force[address[on_floor]]
    total = float(normal.sum())
    if total < MIN_NORMAL_FORCE_N:
        return np.full(2, np.nan), total
    points = contacts.pos[:ncon][on_floor, :2]
    return (normal[:, None] * points).sum(0) / total, total
