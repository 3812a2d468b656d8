"""Style-preserving optimisation for a robot (THESIS-NOTES §F, thesis eq. 4.4-4.12).

    E_style + λ1 E_ring + λ2 (E_angle + E_velocity + E_collision)

Variables: the key postures (start, mid and end of every task; consecutive tasks share
the state between them) as the robot's chain joints, and each task's duration and mid
timing. The skill parameters s are measured on those postures exactly as on a person
(stylemotion.spatial.features), so E_style = Σ ((s̄_i - s_i)/σ_i)² (σ the floored
standard deviation) scores what the robot really does; a parameter it cannot reach
(torso roll on TALOS, the stance with the base fixed) costs what it costs. The start is
"the mean": each key posture is the IK of the style's mean skill parameters.

Reconstruction (thesis §4.3.2): natural cubic spline through the key frames at the
times given by the durations and mid timings (in joint space, through the key-frame IK
solutions), base and legs fixed in the default posture. E_angle / E_velocity: squared
excess of the sampled trajectory over the robot's safety band and speed fraction (as
ratios); E_collision: squared penetration (in cm) of the right hand, forearm and upper
arm capsules into the torso, pelvis and thighs beyond a clearance. E_ring:
|r_goal - r_ring|², the ring flying from the hand state at peak speed in RELEASE.

Soft mode: scipy.optimize.least_squares(method="lm") (Levenberg-Marquardt, as the
thesis). Hard mode (the thesis' future work): SLSQP on E_style with the landing,
joint band, speed fraction and clearance as inequality constraints.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares, minimize

from stylemotion.errors import StylemotionError
from stylemotion.spatial import ballistic
from stylemotion.spatial.arm import ArmChain
from stylemotion.spatial.features import ANGLE_FEATURES, POSTURE_FEATURES
from stylemotion.spatial.style import Style
from stylemotion.spatial.taskmodel import task_model

LAMBDA_RING = 1e5          # λ1 (per m²): 5 cm off the goal costs 250 (E_style ~ tens)
LAMBDA_LIMITS = 1e4        # λ2
ANGLE_AIM = 0.97           # the optimiser aims inside this fraction of the band ...
SPEED_AIM = 0.93           # ... and of the speed bound (samples miss a little of a peak)
CLEARANCE_M = 0.01         # capsules closer than this count as touching
COLLISION_UNIT_M = 0.01    # penetration measured in cm in E_collision
SAMPLE_HZ = 60.0           # trajectory samples for the limit terms during optimisation
COLLISION_HZ = 30.0
RELEASE_HZ = 240.0
RING_TOL_M = 0.02          # hard mode: the landing within this of the goal
MIN_DURATION_S = 0.08
_ANGLE = np.array([f in ANGLE_FEATURES for f in POSTURE_FEATURES])


@dataclass
class Evaluation:
    key_times: np.ndarray
    key_q: np.ndarray
    skills: dict[str, np.ndarray]
    style_residual: np.ndarray
    landing: np.ndarray | None
    release: dict | None
    angle_ratio: np.ndarray        # (samples, joints) |q - centre| / half-range
    speed_ratio: np.ndarray        # (samples, joints) |qdot| / velocity limit
    clearance: np.ndarray          # (samples, pairs) metres


@dataclass
class ImitationResult:
    motion: object
    evaluation: Evaluation
    terms: dict[str, float]
    x: np.ndarray
    seconds: float
    solver: dict
    report: dict = field(default_factory=dict)


class StyleProblem:
    """One robot imitating one style (one task model)."""

    def __init__(self, style: Style, robot, goal_m: float | None = 2.5, drag: float = 0.0,
                 lambda_ring: float | None = None, lambda_limits: float | None = None):
        self.style = style
        self.model = task_model(style.task_model)
        self.robot = robot
        self.chain = ArmChain(robot)
        self.ring = self.model.name == "ringtoss" and goal_m is not None
        self.goal = np.array([float(goal_m), 0.0]) if self.ring else None
        self.drag = float(drag)
        self.l1 = LAMBDA_RING if lambda_ring is None else float(lambda_ring)
        self.l2 = LAMBDA_LIMITS if lambda_limits is None else float(lambda_limits)
        if self.l1 < 0 or self.l2 < 0:
            raise StylemotionError("the weights λ1 and λ2 must not be negative")
        self.tasks = [t.name for t in self.model.tasks]
        self.n_tasks = len(self.tasks)
        self.n_keys = 2 * self.n_tasks + 1
        self.nj = len(self.chain.index)
        self._cache: dict[bytes, Evaluation] = {}
        band_lo = (robot.safe_lower - robot.centre) / robot.half_range
        band_hi = (robot.safe_upper - robot.centre) / robot.half_range
        self.band = np.minimum(-band_lo, band_hi)[self.chain.index]
        self.speed_bound = (robot.safe_velocity / robot.velocity_limit)[self.chain.index]
        self.scale = {}
        for name in self.tasks:
            ts = style.tasks[name]
            self.scale[name] = np.sqrt(ts.floored_variance)

    # ------------------------------------------------------------- variables
    def key_targets(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean posture features (keys, 11) and their IK weights 1/σ."""
        nf = len(POSTURE_FEATURES)
        target = np.zeros((self.n_keys, nf))
        wsum = np.zeros((self.n_keys, nf))
        for k, name in enumerate(self.tasks):
            ts = self.style.tasks[name]
            std = self.scale[name]
            for slot in range(3):
                key = 2 * k + slot
                m, w = ts.mean[slot * nf:(slot + 1) * nf], 1.0 / std[slot * nf:(slot + 1) * nf] ** 2
                if wsum[key].any():
                    # a shared state: the precision-weighted mean of both tasks' figures
                    d = m - target[key]
                    d[_ANGLE] = (d[_ANGLE] + np.pi) % (2 * np.pi) - np.pi
                    target[key] += d * w / (wsum[key] + w)
                else:
                    target[key] = m
                wsum[key] += w
        return target, np.sqrt(wsum)

    def initial(self) -> np.ndarray:
        """x at the style's mean: key postures by IK, mean durations and mid timings."""
        target, weight = self.key_targets()
        weight = weight.copy()
        weight[:, POSTURE_FEATURES.index("stance_yaw")] = 0.0     # the base is fixed
        keys, q = [], None
        for k in range(self.n_keys):
            q, _ = self.chain.ik(target[k], weight[k], q)
            keys.append(q)
        timing = []
        for name in self.tasks:
            ts = self.style.tasks[name]
            d, frac = ts.mean[-2], np.clip(ts.mean[-1], 0.05, 0.95)
            timing += [np.log(max(d - MIN_DURATION_S, 1e-3)), np.log(frac / (1 - frac))]
        x0 = np.concatenate([np.ravel(keys), timing])
        _, times, durations, _ = self.unpack(x0)
        self.n_samples = max(int(times[-1] * SAMPLE_HZ), 8) + 1
        self.n_collision = max(int(times[-1] * COLLISION_HZ), 6) + 1
        self.n_release = max(int(durations[-1] * RELEASE_HZ), 8) + 1
        return x0

    def unpack(self, x):
        key_q = x[:self.n_keys * self.nj].reshape(self.n_keys, self.nj)
        timing = x[self.n_keys * self.nj:].reshape(self.n_tasks, 2)
        durations = MIN_DURATION_S + np.exp(np.clip(timing[:, 0], -10, 3))
        fracs = np.clip(1.0 / (1.0 + np.exp(-np.clip(timing[:, 1], -30, 30))), 0.02, 0.98)
        times = [0.0]
        for d, f in zip(durations, fracs):
            times += [times[-1] + f * d, times[-1] + d]
        return key_q, np.array(times), durations, fracs

    # ------------------------------------------------------------- evaluation
    def evaluate(self, x) -> Evaluation:
        x = np.asarray(x, dtype=float)
        tag = x.tobytes()
        hit = self._cache.get(tag)
        if hit is not None:
            return hit
        chain = self.chain
        key_q, times, durations, fracs = self.unpack(x)
        feats = np.array([chain.features(q) for q in key_q])
        skills, style_res = {}, []
        for k, name in enumerate(self.tasks):
            vec = np.concatenate([feats[2 * k], feats[2 * k + 1], feats[2 * k + 2],
                                  [durations[k], fracs[k]]])
            skills[name] = vec
            ts = self.style.tasks[name]
            style_res.append(ts.deviation(vec) / self.scale[name])
        sp = chain.spline(times, key_q)
        t_end = times[-1]
        # fixed sample counts (set from the start point): the residual keeps its size
        ts_ = np.concatenate([np.linspace(0, t_end, self.n_samples), times])
        q_s = sp(ts_)
        qd_s = sp(ts_, 1)
        angle = np.abs(q_s - chain.centre) / chain.half
        speed = np.abs(qd_s) / chain.velocity
        tc = np.concatenate([np.linspace(0, t_end, self.n_collision), times])
        clearance = chain.clearances(sp(tc))
        landing = release = None
        if self.ring:
            a, b = times[-3], times[-1]          # RELEASE: the last task
            tr = np.linspace(a, b, self.n_release)
            hand = chain.hand_positions(sp(tr))
            t_rel, p, v = ballistic.release_state(tr, hand)
            landing = ballistic.landing(p, v, self.drag)
            release = {"time_s": t_rel, "position": p, "velocity": v}
        ev = Evaluation(times, key_q, skills, np.concatenate(style_res), landing, release,
                        angle, speed, clearance)
        if len(self._cache) > 256:
            self._cache.clear()
        self._cache[tag] = ev
        return ev

    def limit_residuals(self, ev: Evaluation) -> np.ndarray:
        ang = np.maximum(ev.angle_ratio - ANGLE_AIM * self.band, 0.0).ravel()
        spd = np.maximum(ev.speed_ratio - SPEED_AIM * self.speed_bound, 0.0).ravel()
        col = np.maximum(CLEARANCE_M - ev.clearance, 0.0).ravel() / COLLISION_UNIT_M
        return ang, spd, col

    def set_scale(self, scale: float) -> None:
        """Scale λ1 and λ2 (the continuation of the soft mode)."""
        self._scale = float(scale)

    @property
    def n_style(self) -> int:
        return self.n_tasks * (3 * len(POSTURE_FEATURES) + 2)

    def residuals(self, x) -> np.ndarray:
        ev = self.evaluate(x)
        s = getattr(self, "_scale", 1.0)
        l1, l2 = s * self.l1, s * self.l2
        parts = [ev.style_residual]
        if self.ring:
            parts.append(np.sqrt(l1) * (ev.landing - self.goal))
        ang, spd, col = self.limit_residuals(ev)
        parts += [np.sqrt(l2) * ang, np.sqrt(l2) * spd, np.sqrt(l2) * col]
        return np.concatenate(parts)

    def jacobian(self, x) -> np.ndarray:
        """Jacobian of :meth:`residuals`, using the structure: a key posture moves only
        its own skill parameters, and the spline is linear in the key postures, so the
        limit rows follow from the spline basis; the ring and contact rows use the hand
        and capsule paths linearised about the current trajectory. Timing variables
        (4 for two tasks) by forward differences of the whole residual."""
        x = np.asarray(x, dtype=float)
        ev = self.evaluate(x)
        r0 = self.residuals(x)
        chain, nj, nk = self.chain, self.nj, self.n_keys
        J = np.zeros((len(r0), len(x)))
        key_q, times, _, _ = self.unpack(x)
        nf = len(POSTURE_FEATURES)
        n_style = len(ev.style_residual)
        off = n_style + (2 if self.ring else 0)
        n_s = ev.angle_ratio.shape[0]
        off_ang, off_spd = off, off + n_s * nj
        off_col = off_spd + n_s * nj
        h = 1e-6
        # spline basis at the samples (the spline is linear in the key values)
        eye = np.eye(nk)
        sp_basis = chain.spline(times, eye)
        t_end = times[-1]
        ts_ = np.concatenate([np.linspace(0, t_end, self.n_samples), times])
        B, Bd = sp_basis(ts_), sp_basis(ts_, 1)
        sp = chain.spline(times, key_q)
        q_s, qd_s = sp(ts_), sp(ts_, 1)
        scale = getattr(self, "_scale", 1.0)
        l2 = np.sqrt(scale * self.l2)
        ang_on = ev.angle_ratio - ANGLE_AIM * self.band > 0
        spd_on = ev.speed_ratio - SPEED_AIM * self.speed_bound > 0
        sgn_q, sgn_qd = np.sign(q_s - chain.centre), np.sign(qd_s)
        # contacts: only samples that are in contact have non-zero rows
        tc = np.concatenate([np.linspace(0, t_end, self.n_collision), times])
        Bc = sp_basis(tc)
        col_on = ev.clearance < CLEARANCE_M
        col_rows = np.flatnonzero(col_on.any(axis=1))
        qc_on = sp(tc[col_rows]) if col_rows.size else None
        # ring: hand path and its joint Jacobians on the release grid
        if self.ring:
            a, b = times[-3], times[-1]
            tr = np.linspace(a, b, self.n_release)
            Br = sp_basis(tr)
            q_r = sp(tr)
            hand = chain.hand_positions(q_r)
            Jh = chain.hand_jacobians(q_r)                   # (R, 3, nj)
            sq = np.sqrt(scale * self.l1)
        for k in range(nk):
            pts = np.array([chain.points(key_q[k] + h * e) for e in np.eye(nj)])
            from stylemotion.spatial.features import posture_features
            dF = posture_features(pts, chain.arm_length) - chain.features(key_q[k])
            dF[:, _ANGLE] = (dF[:, _ANGLE] + np.pi) % (2 * np.pi) - np.pi
            dF /= h                                         # (nj, nf)
            slots = []
            if k // 2 < self.n_tasks:
                slots.append((k // 2, k % 2))
            if k % 2 == 0 and k > 0:
                slots.append((k // 2 - 1, 2))
            for j in range(nj):
                c = k * nj + j
                for task, slot in slots:
                    rows = task * (3 * nf + 2) + slot * nf + np.arange(nf)
                    J[rows, c] = dF[j] / self.scale[self.tasks[task]][slot * nf:(slot + 1) * nf]
                J[off_ang + np.arange(n_s) * nj + j, c] = (
                    l2 * ang_on[:, j] * sgn_q[:, j] / chain.half[j] * B[:, k])
                J[off_spd + np.arange(n_s) * nj + j, c] = (
                    l2 * spd_on[:, j] * sgn_qd[:, j] / chain.velocity[j] * Bd[:, k])
                if col_rows.size:
                    dq = np.zeros_like(qc_on)
                    dq[:, j] = h * Bc[col_rows, k]
                    dc = (chain.clearances(qc_on + dq) - ev.clearance[col_rows]) / h
                    npairs = ev.clearance.shape[1]
                    for i, srow in enumerate(col_rows):
                        on = col_on[srow]
                        rows = off_col + srow * npairs + np.flatnonzero(on)
                        J[rows, c] = -l2 * dc[i, on] / COLLISION_UNIT_M
                if self.ring:
                    moved = hand + h * Jh[:, :, j] * Br[:, k:k + 1]
                    _, p, v = ballistic.release_state(tr, moved)
                    J[n_style:n_style + 2, c] = sq * (ballistic.landing(p, v, self.drag)
                                                      - ev.landing) / h
        for c in range(nk * nj, len(x)):
            xp = x.copy()
            xp[c] += 1e-6
            J[:, c] = (self.residuals(xp) - r0) / 1e-6
        return J

    def terms(self, x) -> dict[str, float]:
        ev = self.evaluate(x)
        ang, spd, col = self.limit_residuals(ev)
        ring = float(np.sum((ev.landing - self.goal) ** 2)) if self.ring else 0.0
        t = {"E_style": float(ev.style_residual @ ev.style_residual), "E_ring": ring,
             "E_angle": float(ang @ ang), "E_velocity": float(spd @ spd),
             "E_collision": float(col @ col), "lambda_ring": self.l1,
             "lambda_limits": self.l2}
        t["total"] = (t["E_style"] + self.l1 * ring
                      + self.l2 * (t["E_angle"] + t["E_velocity"] + t["E_collision"]))
        return t

    # ------------------------------------------------------------- hard constraints
    def constraints(self, x) -> np.ndarray:
        """>= 0 when satisfied: per joint band and speed margins, per capsule pair
        clearance, and the landing within RING_TOL_M of the goal."""
        ev = self.evaluate(x)
        out = [ANGLE_AIM * self.band - ev.angle_ratio.max(axis=0),
               SPEED_AIM * self.speed_bound - ev.speed_ratio.max(axis=0),
               (ev.clearance.min(axis=0) - CLEARANCE_M) / COLLISION_UNIT_M]
        if self.ring:
            out.append([(RING_TOL_M ** 2 - np.sum((ev.landing - self.goal) ** 2)) / RING_TOL_M ** 2])
        return np.concatenate([np.atleast_1d(o) for o in out])


def imitate(style: Style, robot, goal_m: float | None = 2.5, lambda_ring=None,
            lambda_limits=None, hard: bool = False, drag: float = 0.0,
            rate_hz: float = 120.0, max_nfev: int | None = None) -> ImitationResult:
    """Phases 2 and 3: optimise the robot's skill parameters for ``style`` and rebuild
    the whole motion. Raises StylemotionError when the style needs a task model the
    robot cannot perform."""
    start = time.perf_counter()
    problem = StyleProblem(style, robot, goal_m, drag, lambda_ring, lambda_limits)
    x0 = problem.initial()
    # Soft (thesis): LM from the mean, with the penalty weights raised in two steps
    # (a continuation: at full weight from the start LM can stall where a limit kinks).
    x = x0
    nfev = 0
    for scale in (1e-2, 1.0):
        problem.set_scale(scale)
        sol = least_squares(problem.residuals, x, jac=problem.jacobian, method="lm",
                            x_scale="jac", max_nfev=max_nfev or 60, xtol=1e-6, ftol=1e-6)
        x, nfev = sol.x, nfev + int(sol.nfev)
    info = {"method": "least_squares lm", "nfev": nfev, "status": int(sol.status),
            "message": sol.message}
    if hard:
        # Hard constraints (the thesis' future work): SLSQP on E_style alone with the
        # band, speed fraction, clearance and landing as inequalities, warm-started at
        # the soft solution (from the mean it costs minutes of finite differences).
        n_style = problem.n_style

        def objective(x):
            r = problem.evaluate(x).style_residual
            return float(r @ r)

        def gradient(x):
            J = problem.jacobian(x)[:n_style]
            return 2.0 * J.T @ problem.evaluate(x).style_residual

        def cons_jac(x):
            c0 = problem.constraints(x)
            out = np.empty((len(c0), len(x)))
            for i in range(len(x)):
                xp = x.copy()
                xp[i] += 1e-6
                out[:, i] = (problem.constraints(xp) - c0) / 1e-6
            return out
        sol = minimize(objective, x, jac=gradient, method="SLSQP",
                       constraints=[{"type": "ineq", "fun": problem.constraints,
                                     "jac": cons_jac}],
                       options={"maxiter": 30, "ftol": 1e-4})
        # keep SLSQP's answer unless it ends less feasible than its warm start (it can
        # stop early on these non-smooth max/min constraints); the report says which
        def violation(z):
            return float(np.maximum(-problem.constraints(z), 0.0).max())
        v_soft, v_hard = violation(x), violation(sol.x)
        kept = "slsqp" if v_hard <= max(v_soft, 1e-6) else "warm start"
        if kept == "slsqp":
            x = sol.x
        info = {"method": "SLSQP", "warm_start": info, "nit": int(sol.nit),
                "status": int(sol.status), "message": str(sol.message),
                "success": bool(sol.success), "kept": kept,
                "violation": {"warm_start": v_soft, "slsqp": v_hard},
                "feasible": bool(np.all(problem.constraints(x) >= -1e-6))}
    problem.set_scale(1.0)
    ev = problem.evaluate(x)
    motion = problem.chain.motion(ev.key_times, ev.key_q, rate_hz, metadata={
        "spatial_style": style.name, "task_model": style.task_model})
    seconds = time.perf_counter() - start
    result = ImitationResult(motion, ev, problem.terms(x), x, seconds, info)
    result.report = build_report(problem, result)
    return result


def build_report(problem: StyleProblem, result: ImitationResult) -> dict:
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    robot, ev, motion = problem.robot, result.evaluation, result.motion
    chain = problem.chain
    model = problem.model
    names = model.parameter_names()
    skills = {t: dict(zip(names, [float(v) for v in ev.skills[t]])) for t in problem.tasks}
    angle = AngleLimit().ratio(motion, robot)
    speed = SpeedLimit().ratio(motion, robot)
    # arm-torso contact on every exported frame, with python-fcl (the robot's own check)
    qfull = list(robot.motion_configurations(motion))
    arm_torso = [(a, "torso") for a in ("right_upper_arm", "right_forearm", "right_hand")
                 if a in chain.caps and "torso" in chain.caps]
    min_torso = min(robot.capsule_distance(q, a, b) for q in qfull[::2] for a, b in arm_torso) \
        if arm_torso else None
    clear = chain.clearances(motion.q[:, chain.index])
    report = {
        "style": problem.style.name, "task_model": model.name, "robot": robot.name,
        "mode": "hard" if result.solver["method"] == "SLSQP" else "soft",
        "solver": result.solver, "seconds": result.seconds,
        "skill_parameters": skills,
        "key_frames": [{"time_s": float(t), "q": dict(zip(chain.names, map(float, q)))}
                       for t, q in zip(ev.key_times, ev.key_q)],
        "terms": result.terms,
        "mahalanobis_to_style": problem.style.mahalanobis(ev.skills),
        "constraints": {
            "max_angle_ratio": float(angle.max()), "angle_bound": float(robot.config.get(
                "safety", {}).get("angle_band", 0.8)),
            "max_speed_ratio": float(speed.max()),
            "speed_bound": float(np.min(robot.safe_velocity / robot.velocity_limit)),
            "min_arm_torso_distance_m": min_torso,
            "min_arm_body_clearance_m": float(clear.min()),
        },
        "frames": motion.n_frames, "rate_hz": motion.rate_hz,
    }
    if problem.ring:
        report["ring"] = {"goal_xy": problem.goal.tolist(), "landing_xy": ev.landing.tolist(),
                          "distance_to_goal_m": float(np.linalg.norm(ev.landing - problem.goal)),
                          "drag_per_m": problem.drag,
                          "release_time_s": ev.release["time_s"],
                          "release_position": ev.release["position"].tolist(),
                          "release_velocity": ev.release["velocity"].tolist()}
    return report
