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
joint band, speed fraction and clearance as inequality constraints (one per sample),
warm-started at the soft solution.

Speed (issue 7: under 2 s per style): the chain kinematics run batched over all samples
(stylemotion.spatial.kinematics), the spline is a precomputed linear basis
(stylemotion.spatial.spline), and the Jacobians use the structure of the problem instead
of one residual evaluation per variable (:meth:`StyleProblem.derivatives`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares, minimize

from stylemotion.blas import one_blas_thread
from stylemotion.errors import StylemotionError
from stylemotion.spatial import ballistic
from stylemotion.spatial.arm import ArmChain
from stylemotion.spatial.features import ANGLE_FEATURES, POSTURE_FEATURES
from stylemotion.spatial.spline import natural_spline_basis, second_derivative_map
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
RING_HALF_M = RING_TOL_M / np.sqrt(2.0)
CONTINUATION = ((1e-2, 60), (1.0, 60))   # soft mode: (penalty scale, LM evaluations)
HARD_STEP = 0.05           # hard mode: SLSQP's box about the soft solution (rad, log s)
HARD_TIMING_STEP = 0.05
HARD_ITERATIONS = 30
LIMIT_SLOTS = 384          # soft mode: angle and speed excesses given to LM (contacts: half)
REPORT_FCL_BAND_M = 0.005  # report: python-fcl on the frames this close to the nearest one,
REPORT_FCL_FRAMES = 12     # at most this many
FEASIBLE_TOL = 1e-6        # hard mode: constraint violation counted as none
HARD_PATIENCE = 8          # iterations without a better feasible point before stopping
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


MIN_WEIGHT = 1e-3   # a zero weight would drop a key-posture target altogether


def parameter_weights(model, weights: dict | None) -> np.ndarray:
    """Per skill parameter of ``model``: the weight of its kind (the name after
    'start.', 'mid.' or 'end.', e.g. 'hand_z', 'duration'), default 1."""
    names = model.parameter_names()
    kinds = [n.split(".", 1)[-1] for n in names]
    out = np.ones(len(names))
    for kind, value in (weights or {}).items():
        if kind not in kinds:
            raise StylemotionError(
                f"unknown skill parameter '{kind}' for the {model.name} task; the weights "
                f"are for {', '.join(dict.fromkeys(kinds))}")
        value = float(value)
        if not np.isfinite(value) or value < 0:
            raise StylemotionError(f"the weight of {kind} must be a number >= 0, not {value}")
        out[[i for i, k in enumerate(kinds) if k == kind]] = max(value, MIN_WEIGHT)
    return out


class StyleProblem:
    """One robot imitating one style (one task model)."""

    def __init__(self, style: Style, robot, goal_m: float | None = 2.5, drag: float = 0.0,
                 lambda_ring: float | None = None, lambda_limits: float | None = None,
                 weights: dict | None = None):
        self.style = style
        self.model = task_model(style.task_model)
        self.robot = robot
        self.chain = ArmChain(robot)
        self.ring = self.model.name == "ringtoss" and goal_m is not None
        if self.ring:
            # the goal is the landing point (goal_m, 0) ahead of the player's stance: at
            # zero or behind, the throw is no throw (and "0 cm from the goal" a lie)
            goal_m = float(goal_m)
            if not np.isfinite(goal_m) or goal_m <= 0.0:
                raise StylemotionError(f"the ring-toss goal distance must be a positive "
                                       f"number of metres ahead, not {goal_m:g}")
        self.goal = np.array([float(goal_m), 0.0]) if self.ring else None
        self.drag = ballistic.check_drag(drag)
        self.l1 = LAMBDA_RING if lambda_ring is None else float(lambda_ring)
        self.l2 = LAMBDA_LIMITS if lambda_limits is None else float(lambda_limits)
        # NaN passes a "< 0" test and inf makes LM's residuals non-finite
        if not (np.isfinite(self.l1) and np.isfinite(self.l2)):
            raise StylemotionError("the weights λ1 and λ2 must be finite numbers, not "
                                   f"{self.l1:g} and {self.l2:g}")
        if self.l1 < 0 or self.l2 < 0:
            raise StylemotionError("the weights λ1 and λ2 must not be negative")
        self.tasks = [t.name for t in self.model.tasks]
        self.n_tasks = len(self.tasks)
        self.n_keys = 2 * self.n_tasks + 1
        self.nj = len(self.chain.index)
        self._cache: dict[bytes, Evaluation] = {}
        self._basis_cache: dict[bytes, dict] = {}
        self._deriv_cache: dict = {}
        band_lo = (robot.safe_lower - robot.centre) / robot.half_range
        band_hi = (robot.safe_upper - robot.centre) / robot.half_range
        self.band = np.minimum(-band_lo, band_hi)[self.chain.index]
        self.speed_bound = (robot.safe_velocity / robot.velocity_limit)[self.chain.index]
        self.weights = parameter_weights(self.model, weights)
        # A weight w on a skill parameter scales its style residual by sqrt(w): folded
        # into the residual's scale, so the key-posture targets and the Jacobians
        # follow it without a term of their own.
        self.scale = {}
        for name in self.tasks:
            ts = style.tasks[name]
            self.scale[name] = np.sqrt(ts.floored_variance) / np.sqrt(self.weights)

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
        n_limit = (self.n_samples + len(times)) * self.nj
        self.n_slots = (min(n_limit, LIMIT_SLOTS), min(n_limit, LIMIT_SLOTS),
                        min((self.n_collision + len(times)) * len(self.chain.pairs),
                            LIMIT_SLOTS // 2))
        return x0

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) of x: the key postures inside the chain's band, the timing
        variables free."""
        n = self.n_keys * self.nj
        size = n + 2 * self.n_tasks
        lb, ub = np.full(size, -np.inf), np.full(size, np.inf)
        lb[:n], ub[:n] = np.tile(self.chain.lo, self.n_keys), np.tile(self.chain.hi, self.n_keys)
        return lb, ub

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
    def _bases(self, times: np.ndarray) -> dict:
        """Spline bases (the spline is linear in the key postures) at the limit,
        collision and release samples for one set of key times; fixed sample counts
        (set from the start point), so the residual keeps its size."""
        tag = times.tobytes()
        hit = self._basis_cache.get(tag)
        if hit is not None:
            return hit
        t_end = times[-1]
        ts = np.concatenate([np.linspace(0, t_end, self.n_samples), times])
        tc = np.concatenate([np.linspace(0, t_end, self.n_collision), times])
        tr = np.linspace(times[-3], times[-1], self.n_release) if self.ring else np.zeros(0)
        # one basis call for all three sample sets (RELEASE is the last task)
        S = second_derivative_map(times)
        B0 = natural_spline_basis(times, np.concatenate([ts, tc, tr]), S=S)
        ns, nc = len(ts), len(tc)
        out = {"ts": ts, "B": B0[:ns], "Bd": natural_spline_basis(times, ts, 1, S=S), "tc": tc,
               "Bc": B0[ns:ns + nc]}
        if self.ring:
            out["tr"], out["Br"] = tr, B0[ns + nc:]
        if len(self._basis_cache) > 64:
            self._basis_cache.clear()
        self._basis_cache[tag] = out
        return out

    def _style_parts(self, feats, durations, fracs):
        skills, res = {}, []
        for k, name in enumerate(self.tasks):
            vec = np.concatenate([feats[2 * k], feats[2 * k + 1], feats[2 * k + 2],
                                  [durations[k], fracs[k]]])
            skills[name] = vec
            res.append(self.style.tasks[name].deviation(vec) / self.scale[name])
        return skills, np.concatenate(res)

    def evaluate(self, x) -> Evaluation:
        x = np.asarray(x, dtype=float)
        tag = x.tobytes()
        hit = self._cache.get(tag)
        if hit is not None:
            return hit
        chain = self.chain
        key_q, times, durations, fracs = self.unpack(x)
        b = self._bases(times)
        feats = chain.features(key_q)
        skills, style_res = self._style_parts(feats, durations, fracs)
        angle = np.abs(b["B"] @ key_q - chain.centre) / chain.half
        speed = np.abs(b["Bd"] @ key_q) / chain.velocity
        q_c = b["Bc"] @ key_q
        clearance = chain.clearances(q_c)
        landing = release = None
        if self.ring:
            hand = chain.hand_positions(b["Br"] @ key_q)
            t_rel, p, v = ballistic.release_state(b["tr"], hand)
            landing = ballistic.landing(p, v, self.drag)
            release = {"time_s": t_rel, "position": p, "velocity": v,
                       "peak": ballistic.peak_sample(b["tr"], hand)}
        ev = Evaluation(times, key_q, skills, style_res, landing, release,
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

    def slots(self, ev: Evaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Entries of the angle, speed and contact terms given to LM: the largest
        excesses, at most LIMIT_SLOTS of each. The inactive entries are zero in the
        residual and in its Jacobian, so leaving them out changes neither the sum of
        squares nor LM's model (row order does not matter to it) while no more than
        that many are active; beyond, the smallest excesses wait (the full terms are
        still what :meth:`terms` reports and the motion is checked on every frame)."""
        out = []
        for values, k in zip(self.limit_residuals(ev), self.n_slots):
            if k >= len(values):
                out.append(np.arange(len(values)))
                continue
            active = np.flatnonzero(values > 0)
            if len(active) > k:
                active = np.sort(active[np.argpartition(-values[active], k - 1)[:k]])
            # then inactive entries in order, so the slots stay put under small steps
            rest = np.flatnonzero(values <= 0)[:k - len(active)]
            out.append(np.concatenate([active, rest]))
        return tuple(out)

    def residuals(self, x) -> np.ndarray:
        ev = self.evaluate(x)
        s = getattr(self, "_scale", 1.0)
        l1, l2 = s * self.l1, s * self.l2
        parts = [ev.style_residual]
        if self.ring:
            parts.append(np.sqrt(l1) * (ev.landing - self.goal))
        terms = self.limit_residuals(ev)
        for values, idx in zip(terms, self.slots(ev)):
            parts.append(np.sqrt(l2) * values[idx])
        return np.concatenate(parts)

    # ------------------------------------------------------------- derivatives
    def derivatives(self, x, collision_rows=None, style_only: bool = False) -> dict:
        """Derivatives of the measured quantities with respect to x, from the
        structure: a key posture moves only its own skill parameters (batched
        finite differences of the features); the spline is linear in the key postures,
        so a sampled joint angle moves with the spline basis; the contact and ring
        terms follow from the joint paths through the capsule distances (batched
        finite differences in q) and the analytic hand Jacobians. The few timing
        variables (durations, mid timings) by finite differences of the bases.

        Returns {"style": (n_style, n), "dq_t"/"dqd_t": (samples, nj, timing) sample
        paths per timing variable, "clear_rows", "clear": (rows, pairs, n),
        "landing": (2, n)}; key-posture columns of the angle and speed ratios are
        sign / scale x basis (see :meth:`jacobian`)."""
        x = np.asarray(x, dtype=float)
        rows = (None if collision_rows is None else np.asarray(collision_rows, dtype=int))
        tag = (x.tobytes(), None if rows is None else rows.tobytes(), style_only)
        if self._deriv_cache.get("tag") == tag:
            return self._deriv_cache["value"]
        ev = self.evaluate(x)
        chain, nj, nk = self.chain, self.nj, self.n_keys
        nz, n = nk * nj, len(x)
        nt = n - nz
        key_q, times, durations, fracs = self.unpack(x)
        b = self._bases(times)
        h = 1e-6
        ht = 1e-6
        eye = np.eye(nj)
        # timing perturbations: bases of the shifted key times
        pert = []
        for c in range(nt):
            xp = x.copy()
            xp[nz + c] += ht
            _, tp, dp_, fp = self.unpack(xp)
            pert.append((tp, dp_, fp, self._bases(tp)))
        # --- style rows
        nf = len(POSTURE_FEATURES)
        feats = chain.features(key_q)
        fj = chain.features(key_q[:, None, :] + h * eye[None])        # (nk, nj, nf)
        dF = fj - feats[:, None, :]
        dF[..., _ANGLE] = (dF[..., _ANGLE] + np.pi) % (2 * np.pi) - np.pi
        dF /= h
        D = np.zeros((self.n_style, n))
        for k in range(nk):
            slots = []
            if k // 2 < self.n_tasks:
                slots.append((k // 2, k % 2))
            if k % 2 == 0 and k > 0:
                slots.append((k // 2 - 1, 2))
            for task, slot in slots:
                srows = task * (3 * nf + 2) + slot * nf + np.arange(nf)
                D[srows, k * nj:(k + 1) * nj] = (
                    dF[k].T / self.scale[self.tasks[task]][slot * nf:(slot + 1) * nf, None])
        for c, (tp, dp_, fp, _bp) in enumerate(pert):
            D[:, nz + c] = (self._style_parts(feats, dp_, fp)[1] - ev.style_residual) / ht
        out = {"style": D, "bases": b}
        if style_only:
            self._deriv_cache = {"tag": tag, "value": out}
            return out
        out["dq_t"] = np.stack([(bp["B"] - b["B"]) @ key_q / ht for *_, bp in pert], -1) \
            if nt else np.zeros(b["B"].shape[:1] + (nj, 0))
        out["dqd_t"] = np.stack([(bp["Bd"] - b["Bd"]) @ key_q / ht for *_, bp in pert], -1) \
            if nt else np.zeros(b["B"].shape[:1] + (nj, 0))
        # --- clearance rows: d clearance / dq at the chosen samples, then the chain rule
        if rows is None:
            rows = np.arange(len(b["tc"]))
        out["clear_rows"] = rows
        if rows.size:
            q_c = b["Bc"][rows] @ key_q
            moved = chain.clearances((q_c[:, None, :] + h * eye[None]).reshape(-1, nj))
            G = (moved.reshape(len(rows), nj, -1) - ev.clearance[rows][:, None, :]) / h
            G = G.transpose(0, 2, 1)                                      # (rows, pairs, nj)
            C = np.empty((len(rows), G.shape[1], n))
            C[:, :, :nz] = np.einsum("rpj,rk->rpkj", G, b["Bc"][rows]).reshape(len(rows), -1, nz)
            if nt:
                dqc = np.stack([(bp["Bc"][rows] - b["Bc"][rows]) @ key_q / ht
                                for *_, bp in pert], -1)                 # (rows, nj, nt)
                C[:, :, nz:] = np.einsum("rpj,rjt->rpt", G, dqc)
            out["clear"] = C
        else:
            out["clear"] = np.zeros((0, len(chain.pairs), n))
        # --- landing: the hand path moves with the spline basis and the hand Jacobians
        if self.ring:
            q_r = b["Br"] @ key_q
            hand, Jh = chain.kin.position_jacobians(q_r, chain.n_points)   # (R,3), (R,3,nj)
            R = len(q_r)
            moved = (hand[None, None] + h * b["Br"].T[:, None, :, None]
                     * Jh.transpose(2, 0, 1)[None]).reshape(nz, R, 3)
            # on the current peak's piece (a step that makes another sample the fastest
            # jumps the landing: no derivative, and a huge false one stalls LM)
            peak = ev.release["peak"]
            _, p_k, v_k = ballistic.release_states(b["tr"], moved, peak)
            p0, v0 = ev.release["position"], ev.release["velocity"]
            dP = np.empty((3, n))
            dV = np.empty((3, n))
            dP[:, :nz], dV[:, :nz] = ((p_k - p0) / h).T, ((v_k - v0) / h).T
            for c, (*_, bp) in enumerate(pert):
                # shifted key times: the joint path moves by (B' - B) Z, the hand by the
                # Jacobian times that, and the release grid itself moves with them
                dq = (bp["Br"] - b["Br"]) @ key_q
                moved_t = hand + np.einsum("rij,rj->ri", Jh, dq)
                _, p_t, v_t = ballistic.release_state(bp["tr"], moved_t, peak)
                dP[:, nz + c], dV[:, nz + c] = (p_t - p0) / ht, (v_t - v0) / ht
            # the flight itself: d landing / d (p, v) by differences of the flight
            hl = 1e-7
            st = np.concatenate([p0, v0])
            pv = st[None] + hl * np.eye(6)
            L = ballistic.landing_batch(pv[:, :3], pv[:, 3:], self.drag)
            dL = ((L - ev.landing) / hl).T                                  # (2, 6)
            out["landing"] = dL[:, :3] @ dP + dL[:, 3:] @ dV
        self._deriv_cache = {"tag": tag, "value": out}
        return out

    def jacobian(self, x) -> np.ndarray:
        """Jacobian of :meth:`residuals` (see :meth:`derivatives`); the limit and
        contact rows are non-zero only where their term is active."""
        x = np.asarray(x, dtype=float)
        ev = self.evaluate(x)
        chain = self.chain
        n = len(x)
        scale = getattr(self, "_scale", 1.0)
        l2 = np.sqrt(scale * self.l2)
        col_on = ev.clearance < CLEARANCE_M
        d = self.derivatives(x, np.flatnonzero(col_on.any(axis=1)))
        b = d["bases"]
        n_style = len(ev.style_residual)
        off = n_style + (2 if self.ring else 0)
        ka, ks, kc = self.n_slots
        J = np.zeros((off + ka + ks + kc, n))
        J[:n_style] = d["style"]
        if self.ring:
            J[n_style:off] = np.sqrt(scale * self.l1) * d["landing"]
        key_q = ev.key_q
        ang, spd, col = self.limit_residuals(ev)
        ia, is_, ic = self.slots(ev)
        on = np.flatnonzero(ang[ia] > 0)
        if on.size:
            coef = l2 * np.sign(b["B"] @ key_q - chain.centre) / chain.half
            J[off + on] = self._path_rows(coef, b["B"], d["dq_t"], n, ia[on])
        on = np.flatnonzero(spd[is_] > 0)
        if on.size:
            coef = l2 * np.sign(b["Bd"] @ key_q) / chain.velocity
            J[off + ka + on] = self._path_rows(coef, b["Bd"], d["dqd_t"], n, is_[on])
        rows = d["clear_rows"]
        on = np.flatnonzero(col[ic] > 0)
        if on.size:
            P = ev.clearance.shape[1]
            sample, pair = np.divmod(ic[on], P)
            where = np.searchsorted(rows, sample)
            J[off + ka + ks + on] = -l2 / COLLISION_UNIT_M * d["clear"][where, pair]
        return J

    def _path_rows(self, coef, B, dq_t, n, flat=None):
        """Rows (len(flat), n) of coef[s, j] * d q(s, j) / dx for the entries
        ``flat`` = s * joints + j (default all): the basis B[s, k] in column k * nj + j,
        the timing paths dq_t[s, j, :] in the timing columns."""
        S, nj = coef.shape
        nk = B.shape[1]
        if flat is None:
            flat = np.arange(S * nj)
        s_idx, j_idx = np.divmod(flat, nj)
        c = coef[s_idx, j_idx]
        out = np.zeros((len(flat), n))
        cols = np.arange(nk)[None, :] * nj + j_idx[:, None]
        out[np.arange(len(flat))[:, None], cols] = c[:, None] * B[s_idx]
        out[:, nk * nj:] = c[:, None] * dq_t[s_idx, j_idx]
        return out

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
    def constraints(self, x, rows: dict | None = None) -> np.ndarray:
        """>= 0 when satisfied, one per sample: every joint's band and speed margin at
        every limit sample, every capsule pair's clearance at every collision sample,
        and the landing within RING_TOL_M of the goal; ``rows`` (from :meth:`screen`)
        keeps a subset of the sample constraints."""
        ev = self.evaluate(x)
        out = [(ANGLE_AIM * self.band - ev.angle_ratio).ravel(),
               (SPEED_AIM * self.speed_bound - ev.speed_ratio).ravel(),
               ((ev.clearance - CLEARANCE_M) / COLLISION_UNIT_M).ravel()]
        if rows is not None:
            out = [o[rows[k]] for o, k in zip(out, ("angle", "speed", "clearance"))]
        if self.ring:
            # the landing in the square of half-width RING_TOL_M / sqrt 2 about the goal
            # (inside the RING_TOL_M circle; linear, so its gradient never vanishes)
            off = (ev.landing - self.goal) / RING_HALF_M
            out.append(np.concatenate([1.0 - off, 1.0 + off]))
        return np.concatenate([np.atleast_1d(o) for o in out])

    def constraint_jacobian(self, x, rows: dict | None = None) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        ev = self.evaluate(x)
        chain, n = self.chain, len(x)
        S, P = ev.clearance.shape
        if rows is None:
            rows = {"angle": np.arange(ev.angle_ratio.size),
                    "speed": np.arange(ev.speed_ratio.size), "clearance": np.arange(S * P)}
        samples_c = np.unique(rows["clearance"] // P)
        d = self.derivatives(x, samples_c)
        b = d["bases"]
        key_q = ev.key_q
        coef_a = -np.sign(b["B"] @ key_q - chain.centre) / chain.half
        coef_s = -np.sign(b["Bd"] @ key_q) / chain.velocity
        pos = np.searchsorted(samples_c, rows["clearance"] // P)
        parts = [self._path_rows(coef_a, b["B"], d["dq_t"], n, rows["angle"]),
                 self._path_rows(coef_s, b["Bd"], d["dqd_t"], n, rows["speed"]),
                 d["clear"][pos, rows["clearance"] % P] / COLLISION_UNIT_M]
        if self.ring:
            parts += [-d["landing"] / RING_HALF_M, d["landing"] / RING_HALF_M]
        return np.vstack(parts)

    def screen(self, x, angle_margin: float = 0.15, speed_margin: float = 0.15,
               clearance_margin_m: float = 0.03) -> dict:
        """The sample constraints near enough to their bound at ``x`` to matter for a
        local solver (ratio within the margins of its aim, capsules within the margin
        of the clearance); the rest are checked after the solve (see :func:`imitate`)."""
        ev = self.evaluate(x)
        angle = ev.angle_ratio > ANGLE_AIM * self.band - angle_margin
        speed = ev.speed_ratio > SPEED_AIM * self.speed_bound - speed_margin
        clear = ev.clearance < CLEARANCE_M + clearance_margin_m
        return {"angle": np.flatnonzero(angle.ravel()), "speed": np.flatnonzero(speed.ravel()),
                "clearance": np.flatnonzero(clear.ravel())}


def _excess(problem, ev) -> float:
    """How far the sampled motion goes beyond the band or the speed bound (0 inside)."""
    return max(float((ev.angle_ratio - problem.band).max()),
               float((ev.speed_ratio - problem.speed_bound).max()), 0.0)


def _ring_miss(problem, ev) -> float:
    """The landing's distance to the goal (0 for a task without a ring)."""
    return float(np.linalg.norm(ev.landing - problem.goal)) if problem.ring else 0.0


def imitate(style: Style, robot, goal_m: float | None = 2.5, lambda_ring=None,
            lambda_limits=None, hard: bool = False, drag: float = 0.0,
            rate_hz: float = 120.0, max_nfev: int | None = None,
            weights: dict | None = None) -> ImitationResult:
    """Phases 2 and 3: optimise the robot's skill parameters for ``style`` and rebuild
    the whole motion. ``weights``: {skill-parameter kind: weight} in E_style (default
    1 each). Raises StylemotionError when the style needs a task model the robot
    cannot perform."""
    # The matrices here are small: a multi-threaded BLAS only spins its threads
    # (a 2190 x 49 QR takes 30x longer with OpenBLAS threads on a busy 2-core machine).
    with one_blas_thread():
        return _imitate(style, robot, goal_m, lambda_ring, lambda_limits, hard, drag,
                        rate_hz, max_nfev, weights)


def _imitate(style, robot, goal_m, lambda_ring, lambda_limits, hard, drag, rate_hz,
             max_nfev, weights=None) -> ImitationResult:
    start = time.perf_counter()
    problem = StyleProblem(style, robot, goal_m, drag, lambda_ring, lambda_limits, weights)
    x0 = problem.initial()
    # Soft (thesis): LM from the mean, with the penalty weights raised in two steps
    # (a continuation: at full weight from the start LM can stall where a limit kinks).
    x = x0
    nfev = 0
    for scale, budget in CONTINUATION:
        problem.set_scale(scale)
        sol = least_squares(problem.residuals, x, jac=problem.jacobian, method="lm",
                            x_scale="jac", max_nfev=max_nfev or budget, xtol=1e-6, ftol=1e-6)
        x, nfev = sol.x, nfev + int(sol.nfev)
    # LM can stall (xtol after a failed first step) where the landing is ill-conditioned
    # (a flat hand-speed peak): a ring still off the goal gets a fresh LM run
    restarts = 0
    while (problem.ring and restarts < 2 and np.linalg.norm(problem.evaluate(x).landing
                                                             - problem.goal) > RING_TOL_M):
        restarts += 1
        sol = least_squares(problem.residuals, x, jac=problem.jacobian, method="lm",
                            x_scale="jac", max_nfev=max_nfev or CONTINUATION[-1][1],
                            xtol=1e-6, ftol=1e-6)
        x, nfev = sol.x, nfev + int(sol.nfev)
    method = "least_squares lm"
    ev = problem.evaluate(x)
    if _excess(problem, ev) > 0.0:
        # LM can also stall with the penalty still paying for a key posture beyond the
        # band (a style asking for more than the robot has: player C's deep bend on
        # TALOS's torso, LM's step collapsing though the gradient points inside): the
        # key postures are boxed into the band and a bounded trust-region run (scipy's
        # trf) goes on from there. Its answer is kept only if it is no further out of
        # the bounds and its ring no further off the goal (beyond RING_TOL_M) than LM's.
        lb, ub = problem.variable_bounds()
        sol_trf = least_squares(problem.residuals, np.clip(x, lb, ub), jac=problem.jacobian,
                                method="trf", bounds=(lb, ub), x_scale="jac",
                                max_nfev=max_nfev or CONTINUATION[-1][1], xtol=1e-6, ftol=1e-6)
        nfev += int(sol_trf.nfev)
        ev_trf = problem.evaluate(sol_trf.x)
        if _excess(problem, ev_trf) <= _excess(problem, ev) and \
                _ring_miss(problem, ev_trf) <= max(RING_TOL_M, _ring_miss(problem, ev)):
            x, sol = sol_trf.x, sol_trf
            method += ", then trf inside the band"
        else:
            method += " (a bounded trf run tried, not kept)"
    info = {"method": method, "nfev": nfev, "status": int(sol.status),
            "message": sol.message, "restarts": restarts}
    if hard:
        # Hard constraints (the thesis' future work): SLSQP on E_style alone with the
        # band, speed fraction, clearance and landing as inequalities, warm-started at
        # the soft solution, in a box of HARD_STEP about it: the landing and the limits
        # are far from linear over larger steps (SLSQP's first quasi-Newton steps, from
        # an identity model, are the raw gradient), and the penalty solution is already
        # close to the constrained one. E_style is scaled to 1 at the start.
        x_w = x.copy()
        r_w = problem.evaluate(x_w).style_residual
        f_w = max(float(r_w @ r_w), 1e-9)

        def objective(z):
            r = problem.evaluate(z).style_residual
            return float(r @ r) / f_w

        def gradient(z):
            J = problem.derivatives(z, style_only=True)["style"]
            return 2.0 / f_w * (J.T @ problem.evaluate(z).style_residual)

        def violation(z):
            return float(np.maximum(-problem.constraints(z), 0.0).max())

        # The landing is ill-conditioned where the hand speed has a plateau or two
        # near-equal peaks (the release is at the highest speed, which then moves far
        # for a small change), and SLSQP's linear models miss it: keep the best iterate
        # no less feasible than the warm start, and stop once it has not improved for a
        # while. The sample constraints far from their bound at the warm start are left
        # out of the solve (screening) but every iterate is checked on all of them; a
        # violated one joins the set and SLSQP runs again from the best point.
        v_soft = violation(x_w)
        limit = max(v_soft, FEASIBLE_TOL)
        best = {"x": x_w, "f": objective(x_w), "v": v_soft, "stale": 0}

        def better(v, f):
            """Feasible beats infeasible; then the lower E_style; an infeasible point
            counts when it is no worse than the warm start and halves the violation or
            lowers E_style without more violation."""
            if v <= FEASIBLE_TOL:
                return best["v"] > FEASIBLE_TOL or f < best["f"] - 1e-12
            if best["v"] <= FEASIBLE_TOL or v > limit:
                return False
            return v < 0.5 * best["v"] or (v <= best["v"] and f < best["f"] - 1e-12)

        def watch(z):
            v, f = violation(z), objective(z)
            if better(v, f):
                best.update(x=z.copy(), f=f, v=v, stale=0)
            else:
                best["stale"] += 1
                if best["stale"] >= HARD_PATIENCE:
                    raise StopIteration

        rows = problem.screen(x)
        step = np.full(len(x_w), HARD_STEP)
        step[problem.n_keys * problem.nj:] = HARD_TIMING_STEP
        bounds = list(zip(x_w - step, x_w + step))
        nit, rounds = 0, 0
        for rounds in range(1, 4):
            best["stale"] = 0
            cons = {"type": "ineq", "fun": lambda z, r=rows: problem.constraints(z, r),
                    "jac": lambda z, r=rows: problem.constraint_jacobian(z, r)}
            sol = minimize(objective, best["x"], jac=gradient, method="SLSQP", bounds=bounds,
                           callback=watch, constraints=[cons],
                           options={"maxiter": HARD_ITERATIONS, "ftol": 1e-7})
            nit += int(sol.nit)
            seen = min(problem.constraints(sol.x, rows).min(), 0.0)
            if problem.constraints(sol.x).min() >= seen - 1e-9:     # none missed
                break
            more = problem.screen(sol.x)
            rows = {k: np.union1d(rows[k], more[k]) for k in rows}
        kept = "slsqp" if best["x"] is not x_w else "warm start"
        v_hard = violation(sol.x)
        x = best["x"]
        info = {"method": "SLSQP", "warm_start": info, "nit": nit, "rounds": rounds,
                "status": int(sol.status), "message": str(sol.message),
                "success": bool(sol.success), "kept": kept,
                "violation": {"warm_start": v_soft, "slsqp_last": v_hard, "kept": best["v"]},
                "feasible": bool(best["v"] <= FEASIBLE_TOL)}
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
    # arm-torso contact on every exported frame: the batched capsule distances find the
    # closest frames, python-fcl (the robot's own check) measures those
    clear = chain.clearances(motion.q[:, chain.index])
    torso = [i for i, (a, b) in enumerate(chain.pairs) if b == "torso"]
    min_torso = None
    if torso:
        near = clear[:, torso].min(axis=1)
        # distinct postures only (the held start and end repeat), the closest few
        _, first = np.unique(motion.q[:, chain.index], axis=0, return_index=True)
        first = first[near[first] <= near.min() + REPORT_FCL_BAND_M]
        frames = first[np.argsort(near[first])[:REPORT_FCL_FRAMES]]
        qfull = list(robot.motion_configurations(motion))
        min_torso = min(robot.capsule_distance(qfull[f], *chain.pairs[i])
                        for f in frames for i in torso)
    report = {
        "style": problem.style.name, "task_model": model.name, "robot": robot.name,
        "mode": "hard" if result.solver["method"] == "SLSQP" else "soft",
        "solver": result.solver, "seconds": result.seconds,
        "skill_parameters": skills,
        "weights": {k: float(w) for k, w in zip(
            [n.split(".", 1)[-1] for n in names], problem.weights) if w != 1.0},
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
