"""The fast paths of the spatial optimisation against the libraries they stand in for:
batched chain kinematics vs pinocchio, the spline basis vs scipy's natural CubicSpline,
the structured Jacobians vs plain finite differences of the residual and constraints."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.interpolate import CubicSpline

from stylemotion import samples


@pytest.fixture(scope="module", params=["talos", "g1"])
def chain(request):
    from stylemotion.robot import load_robot
    from stylemotion.spatial.arm import ArmChain
    return ArmChain(load_robot(request.param))


def test_batched_kinematics_matches_pinocchio(chain):
    robot = chain.robot
    rng = np.random.default_rng(7)
    # inside the band and well beyond it (the solver's finite differences go anywhere)
    Q = np.vstack([rng.uniform(chain.lo, chain.hi, size=(30, chain.nj)),
                   rng.uniform(-3.0, 3.0, size=(10, chain.nj))])
    rot, pos = chain.kin.placements(Q)
    hand, jac = chain.kin.position_jacobians(Q, chain.n_points)
    worst_p = worst_r = worst_j = 0.0
    for k, q in enumerate(Q):
        qfull = chain.full(q)
        pin.framesForwardKinematics(robot.model, robot.data, qfull)
        for i, fid in enumerate(chain.kin.frames):
            m = robot.data.oMf[fid]
            worst_p = max(worst_p, np.abs(m.translation - pos[k, i]).max())
            worst_r = max(worst_r, np.abs(m.rotation - rot[k, i]).max())
        J = robot.frame_jacobian(qfull, robot.role_frame("right_hand"))[:3, 6 + chain.index]
        worst_j = max(worst_j, np.abs(J - jac[k]).max())
        assert np.abs(robot.data.oMf[chain.hand_fid].translation - hand[k]).max() < 1e-9
    print(f"\n{robot.name}: position {worst_p:.1e} m, rotation {worst_r:.1e}, hand Jacobian {worst_j:.1e}")
    assert worst_p < 1e-9
    assert worst_r < 1e-9
    assert worst_j < 1e-9


def test_batched_capsule_clearances_match_the_robots_capsules(chain):
    from stylemotion.robot.capsules import segment_distance
    robot = chain.robot
    rng = np.random.default_rng(8)
    Q = rng.uniform(chain.lo, chain.hi, size=(12, chain.nj))
    clear = chain.clearances(Q)
    exact = fcl = 0.0
    for k, q in enumerate(Q):
        qfull = chain.full(q)
        robot.kinematics(qfull)
        for j, (a, b) in enumerate(chain.pairs):
            ends = robot.capsule_segment(None, a) + robot.capsule_segment(None, b)
            closed = (segment_distance(*ends) - robot.capsule(a).radius
                      - robot.capsule(b).radius)
            exact = max(exact, abs(closed - clear[k, j]))
            fcl = max(fcl, abs(robot.capsule_distance(qfull, a, b) - clear[k, j]))
    print(f"\n{robot.name}: batched vs closed form {exact:.1e} m, vs python-fcl {fcl:.1e} m")
    assert exact < 1e-9
    assert fcl < 1e-3            # python-fcl's GJK is coarser than the closed form


@pytest.mark.parametrize("n", [2, 3, 5, 7])
def test_spline_basis_is_scipys_natural_cubic_spline(n):
    from stylemotion.spatial.spline import natural_spline_basis
    rng = np.random.default_rng(n)
    knots = np.cumsum(rng.uniform(0.05, 1.0, n))
    values = rng.normal(size=(n, 4))
    t = np.concatenate([np.linspace(knots[0] - 0.3, knots[-1] + 0.3, 257), knots])
    spline = CubicSpline(knots, values, bc_type="natural", axis=0)
    for deriv in (0, 1, 2):
        got = natural_spline_basis(knots, t, deriv) @ values
        assert np.abs(got - spline(t, deriv)).max() < 1e-10 * max(1.0, np.abs(spline(t, deriv)).max())


@pytest.fixture(scope="module")
def ring_problem():
    from stylemotion.robot import load_robot
    from stylemotion.spatial.optimise import StyleProblem
    from stylemotion.spatial.style import extract_style
    from stylemotion.spatial.taskmodel import track_from_capture
    style = extract_style("ringtoss", [track_from_capture(c) for c in samples.ring_toss("B", 8, 0)], "B")
    problem = StyleProblem(style, load_robot("talos"), 2.5)
    x0 = problem.initial()
    # a point with active limit, contact and ring terms
    x = x0 + 0.05 * np.random.default_rng(3).normal(size=len(x0))
    return problem, x


def _differences(fun, x, h=1e-6):
    f0 = fun(x)
    return np.array([(fun(x + h * e) - f0) / h for e in np.eye(len(x))]).T


def test_structured_jacobian_matches_finite_differences(ring_problem):
    problem, x = ring_problem
    J = problem.jacobian(x)
    F = _differences(problem.residuals, x)
    assert J.shape == F.shape
    scale = np.abs(F).max(axis=1, keepdims=True) + 1.0
    err = np.abs(J - F) / scale
    assert np.count_nonzero(problem.limit_residuals(problem.evaluate(x))[0]) > 0
    print(f"\nresidual Jacobian: worst relative error {err.max():.1e} ({J.shape})")
    assert err.max() < 1e-3


def test_constraint_jacobian_matches_finite_differences(ring_problem):
    problem, x = ring_problem
    rows = problem.screen(x)
    for subset in (None, rows):
        J = problem.constraint_jacobian(x, subset)
        F = _differences(lambda z: problem.constraints(z, subset), x)
        scale = np.abs(F).max(axis=1, keepdims=True) + 1.0
        assert J.shape == F.shape
        assert (np.abs(J - F) / scale).max() < 1e-3
