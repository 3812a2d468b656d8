"""Defaults in one place: the thesis' values (THESIS-NOTES), overridable per project."""

RATE_HZ = 120.0            # internal frame rate of the common configuration (§A)
MNSI_S = 0.07              # minimum non-step interval (§D phase 1)
ANGLE_BAND = 0.80          # joint angles inside the central 80 % of the URDF range
SPEED_FRACTION = 0.65      # joint speeds within 65 % of the URDF velocity limit
GRAVITY = 9.81             # m/s^2 (the ring-toss model of §F uses 9.8; see spatial)
NORMAL_STEP_HEIGHT_M = None        # None: a normal step of the captured height (eq. 3.13's h)
STYLISTIC_STEP_THRESHOLD_M = 0.03  # captured mid point this far from the normal one: stylistic
