"""Prints how far retargeting leaves each hand from its target, and whether the arm
could be faster: per robot and capture, the hand's p90 miss where the target is
within reach, how fast the target moves, how fast the arm can move the hand under the
joint speed bound, and the share of reachable frames where the target outruns it.

A hand target that outruns the arm cannot be tracked by any planner inside the speed
bound; the share says how much of a p90 figure the bound alone decides (issue 3: TALOS's
arms at 65 % of their velocity limits on the sample's fast hand moves).
The capacity is measured at the per-frame best posture (multi-start arm-only IK on the
hand target, inside the band, every 4th frame): the sum over joints of |J_i . u| v_i
along the target's direction of motion u.
Run: .venv/bin/python benchmarks/bench_hands.py [--robot talos,g1] [CAPTURE ...]
     default: the sample folk dance (samples.folk_dance(100, 2, 3), as the tests use)
"""
from __future__ import annotations

import argparse

import numpy as np

SEEDS = 24
STRIDE = 4


def _capture(spec):
    if spec == "sample":
        from stylemotion import samples
        return "sample folk dance", samples.folk_dance(100.0, 2, 3).capture
    from stylemotion.capture import load
    return spec.rsplit("/", 1)[-1], load(spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("captures", nargs="*", default=["sample"])
    ap.add_argument("--robot", default="talos,g1")
    args = ap.parse_args()
    from stylemotion.retarget import arms, retarget_with_details
    from stylemotion.robot import load_robot
    rng = np.random.default_rng(1)
    for name in args.robot.split(","):
        robot = load_robot(name)
        for spec in args.captures:
            label, capture = _capture(spec)
            _, details = retarget_with_details(capture, robot)
            tasks = details.targets.tasks
            chest = next(t for t in tasks if t.kind == "chest")
            rate = details.targets.rate_hz
            for side in arms.SIDES:
                hand = next((t for t in tasks if t.kind == "hand" and t.name.startswith(side)),
                            None)
                if hand is None:
                    continue
                elbow = next((t for t in tasks if t.kind == "elbow"
                              and t.name.startswith(side)), hand)
                chain = arms.ArmChain(robot, side, hand.frame, elbow.frame, hand.relative_to,
                                      robot.role_frame("chest"))
                reach = np.linalg.norm(hand.pos, axis=1) <= 0.95 * hand.reach
                miss = details.errors[hand.name]["position"]
                keys = np.arange(0, len(hand.pos), STRIDE)
                keys = keys[reach[keys]]
                if not len(keys):
                    print(f"{name:6s} {label:44s} {side:5s} hand: never within reach")
                    continue
                lo, hi = robot.safe_lower[chain.cols], robot.safe_upper[chain.cols]
                seeds = lo + (hi - lo) * rng.uniform(0.05, 0.95, (SEEDS, len(lo)))
                x0 = np.repeat(seeds[None], len(keys), 0).reshape(-1, len(lo))
                rot = np.repeat(chest.rot[keys], SEEDS, 0)
                goal = np.repeat(hand.pos[keys], SEEDS, 0)
                x, _ = arms.solve_batch(chain, rot, goal, goal, x0, lo, hi,
                                        robot.default_q[chain.cols], 1.0, 0.0, 1e-6,
                                        iterations=40)
                got, *_ = chain.fk(rot, x)
                err = np.linalg.norm(got - goal, axis=1).reshape(len(keys), SEEDS)
                best = x.reshape(len(keys), SEEDS, -1)[np.arange(len(keys)), err.argmin(1)]
                velocity = np.gradient(hand.pos, axis=0)[keys] * rate
                speed = np.linalg.norm(velocity, axis=1)
                u = velocity / np.maximum(speed[:, None], 1e-9)
                capacity = arms.hand_speed_capacity(chain, chest.rot[keys], best, u,
                                                    robot.safe_velocity[chain.cols])
                print(f"{name:6s} {label:44s} {side:5s} hand p90 miss "
                      f"{100 * np.percentile(miss[reach], 90):5.1f} cm where reachable "
                      f"({reach.mean():.0%} of frames; best posture within 5 cm in "
                      f"{(err.min(1) < 0.05).mean():.0%}); target speed p90 "
                      f"{np.percentile(speed, 90):.1f} m/s, max {speed.max():.1f}; arm "
                      f"capacity median {np.median(capacity):.1f} m/s; target faster "
                      f"in {(speed > capacity).mean():.1%} of reachable frames")


if __name__ == "__main__":
    main()
