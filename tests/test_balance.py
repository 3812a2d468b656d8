"""Balance building blocks: support polygons, desired ZMP, Algorithm 3.1, the ZMP filter."""
import numpy as np

from stylemotion import balance


def test_polygon_margin_inside_outside_and_degenerate():
    square = balance.convex_hull_2d(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]))
    assert len(square) == 4
    assert np.isclose(balance.polygon_margin([0.5, 0.5], square), 0.5)
    assert np.isclose(balance.polygon_margin([0.9, 0.5], square), 0.1)
    assert np.isclose(balance.polygon_margin([1.5, 0.5], square), -0.5)
    assert np.isclose(balance.polygon_margin([2.0, 2.0], square), -np.sqrt(2))
    segment = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert np.isclose(balance.polygon_margin([0.5, 0.2], segment), -0.2)


def _lipm_zmp(waist, z, dt):
    acc = np.zeros_like(waist)
    acc[1:-1] = (waist[2:] - 2 * waist[1:-1] + waist[:-2]) / dt ** 2
    return waist - z / 9.81 * acc


def test_cart_table_filter_reaches_the_desired_zmp_of_a_cart_table_model():
    dt, z = 1 / 120, 0.9
    t = np.arange(0, 4, dt)
    desired = np.stack([0.1 * np.sign(np.sin(2 * np.pi * t / 2)) * (t > 0.5) * (t < 3.5),
                        np.zeros_like(t)], 1)
    waist0 = np.zeros_like(desired)
    waist, zmp, history = balance.compensate_waist(
        waist0, lambda w: _lipm_zmp(w, z, dt), desired, z, dt, iterations=3)
    assert history[0] > 0.05
    interior = slice(2, -2)
    assert np.sqrt(np.mean((zmp[interior] - desired[interior]) ** 2)) < 1e-3
    # The segment's boundary waist does not move (segments graft onto each other there).
    assert np.allclose(waist[0], 0) and np.allclose(waist[-1], 0)


def test_desired_zmp_sits_under_stance_foot_and_travels_during_stand():
    t = np.arange(0, 3, 1 / 120)
    left = np.tile([0.0, 0.1], (len(t), 1))
    right = np.tile([0.0, -0.1], (len(t), 1))
    swing = np.zeros(len(t), int)
    swing[(t > 0.5) & (t < 1.0)] = 1          # left swings: right supports
    swing[(t > 1.5) & (t < 2.0)] = 2          # right swings: left supports
    zmp = balance.desired_zmp(t, left, right, swing)
    assert np.allclose(zmp[(t > 0.6) & (t < 0.9)], [0.0, -0.1])
    assert np.allclose(zmp[(t > 1.6) & (t < 1.9)], [0.0, 0.1])
    between = zmp[(t > 1.0) & (t < 1.5), 1]
    assert np.all(np.diff(between) >= -1e-12) and between[0] < -0.09 and between[-1] > 0.09
    assert np.allclose(zmp[0], [0, 0], atol=1e-4) and np.allclose(zmp[-1], [0, 0], atol=1e-4)


def test_initial_waist_leans_toward_the_support_foot_at_step_mid_times():
    t = np.arange(0, 3, 1 / 120)
    left = np.tile([0.0, 0.1], (len(t), 1))
    right = np.tile([0.0, -0.1], (len(t), 1))
    waist = balance.initial_waist(t, left, right, [(0.5, 0.75, "left"), (1.5, 1.75, "right")],
                                  weight=0.8)
    i1, i2 = np.searchsorted(t, [0.75, 1.75])
    assert np.isclose(waist[i1, 1], -0.06, atol=1e-3)     # 0.8 toward the right foot
    assert np.isclose(waist[i2, 1], 0.06, atol=1e-3)
    assert np.allclose(waist[0], [0, 0]) and np.allclose(waist[-1], [0, 0], atol=1e-9)
