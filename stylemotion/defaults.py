"""Defaults in one place: the thesis' values (THESIS-NOTES), overridable per project."""

RATE_HZ = 120.0            # internal frame rate of the common configuration (§A)
MNSI_S = 0.07              # minimum non-step interval (§D phase 1)
ANGLE_BAND = 0.80          # joint angles inside the central 80 % of the URDF range
SPEED_FRACTION = 0.65      # joint speeds within 65 % of the URDF velocity limit
GRAVITY = 9.81             # m/s^2 (the ring-toss model of §F uses 9.8; see spatial)
NORMAL_STEP_HEIGHT_M = None        # None: a normal step of the captured height (eq. 3.13's h)
STYLISTIC_STEP_THRESHOLD_M = 0.03  # captured mid point this far from the normal one: stylistic
# Temporal scaling (THESIS-NOTES §D), robot side.
ROBOT_STEP_HEIGHT_M = 0.05         # eq. 3.13's h for a normal robot step (sole above floor)
MIN_STEP_S = 0.12                  # a STEP is never retimed shorter than this
STRIDE_FLOOR = 0.03                # stride scale below which a STEP becomes standing still
SQUAT_DEPTH_FLOOR = 0.3            # a SQUAT's depth is reduced to this fraction before ...
SQUAT_EXPAND_STEPS = 2             # ... its period is expanded this many times, then removed
SPEED_PLAN_MARGIN = 0.97           # plans aim at this fraction of the speed bound
LEG_CLEARANCE_M = 0.005            # capsule pairs closer than this count as a collision
FLOOR_TOLERANCE_M = 0.005          # a sole point deeper below the floor is a fault
SOLE_ON_FLOOR_M = 0.005            # a sole with every corner this near the floor stands
SOLE_SLIDE_MPS = 0.05             # ... and slides moving faster than this (issue 3's slip)
ZMP_PLAN_MARGIN_M = 0.04           # the desired ZMP keeps this far inside a sole
INSPECTOR_ITERATIONS = 25          # cap of the fault inspector loop

# Tempo ratios (to the capture's tempo) a plan is made for; a project, a tempo map, a
# tempo line or a CLI option outside them is refused where it is given
TEMPO_RANGE = (0.1, 10.0)
