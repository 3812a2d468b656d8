"""Defaults in one place: the thesis' values (THESIS-NOTES), overridable per project."""

RATE_HZ = 120.0            # internal frame rate of the common configuration (§A)
MNSI_S = 0.07              # minimum non-step interval (§D phase 1)
ANGLE_BAND = 0.80          # joint angles inside the central 80 % of the URDF range
SPEED_FRACTION = 0.65      # joint speeds within 65 % of the URDF velocity limit
GRAVITY = 9.81             # m/s^2 (the ring-toss model of §F uses 9.8; see spatial)
