"""What temporal scaling changes in the bundled sample at tempo 1.0, 1.5 and 2.0.

    .venv/bin/python docs/tempo_changes.py            # writes docs/tempo_changes.{md,png}

The sample project (projects/folk_dance.smproj) is generated on its robot (TALOS)
through the one path, ``stylemotion.pipeline.generate(project, tempo=s)``. Every figure
on the page comes from this run: the report's ``modifications`` (which task, which
phase, how much) and measurements on the generated motion itself (sole heights and
strides by forward kinematics, waist height, joint angles, the limit objects' ratios).
Nothing is typed by hand, so the page is regenerated whenever the method changes.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:          # run as a plain script from a checkout
    sys.path.insert(0, str(ROOT))

PROJECT = ROOT / "projects" / "folk_dance.smproj"
TEMPOS = (1.0, 1.5, 2.0)
COMMAND = ".venv/bin/python docs/tempo_changes.py"
CONTACT_Z_M = 0.002        # a sole higher than this is in the air (no planned contact)
SLOWED_RAD = 0.005         # a time-local slow-down smaller than this is not worth a word
_LAYER = re.compile(r"layer (\d+)( beyond the keyposes)? x([0-9.]+)")


# ------------------------------------------------------------------ generation


def load_sample(path: Path = PROJECT):
    from stylemotion.project import load_project
    return load_project(path)


def generate_at(project, tempo: float, method: str | None = None):
    """The Generation of ``project`` at ``tempo`` through the one path."""
    from stylemotion.pipeline import generate
    return generate(project, tempo=tempo, **({"method": method} if method else {}))


def choreography_of(generation):
    """The source-timing skill parameters (STEPs, SQUATs) the scaling started from;
    cheap (measured on the cached retargeted motion)."""
    from stylemotion.temporal import build_choreography
    return build_choreography(generation.sequence, generation.source_motion,
                              generation.robot)


# ------------------------------------------------------------------ modifications


def amount_of(mod: dict) -> float | None:
    """The modification's amount as one number: ``by`` (a factor, a length, a count)
    or, for a translation [dx, dy], its length. None when it has no numeric amount."""
    by = mod.get("by")
    if isinstance(by, bool):
        return None
    if isinstance(by, (int, float, np.integer, np.floating)):
        v = float(by)
        return v if np.isfinite(v) else None
    if isinstance(by, (list, tuple)) and by and all(
            isinstance(x, (int, float, np.integer, np.floating)) for x in by):
        return float(np.linalg.norm(np.asarray(by, float)))
    return None


def modification_problems(mods: list[dict]) -> list[str]:
    """Modifications that do not say which task, which phase and how much."""
    bad = []
    for k, m in enumerate(mods):
        if not str(m.get("task", "")).strip():
            bad.append(f"#{k}: no task ({m})")
        if not str(m.get("phase", "")).strip():
            bad.append(f"#{k}: no phase ({m})")
        if amount_of(m) is None:
            bad.append(f"#{k}: no numeric amount ({m})")
    return bad


def modification_kinds(mods: list[dict]) -> "OrderedDict[tuple, dict]":
    """(phase, what) -> {count, tasks, min, max} in the order first recorded."""
    out: OrderedDict = OrderedDict()
    for m in mods:
        key = (str(m.get("phase")), str(m.get("what")))
        e = out.setdefault(key, {"count": 0, "tasks": set(), "min": np.inf, "max": -np.inf})
        e["count"] += 1
        e["tasks"].add(str(m.get("task")))
        a = amount_of(m)
        if a is not None:
            e["min"], e["max"] = min(e["min"], a), max(e["max"], a)
    return out


def modification_keys(mods: list[dict]) -> set:
    """(task, phase, what) of every modification (to compare two tempos)."""
    return {(str(m.get("task")), str(m.get("phase")), str(m.get("what"))) for m in mods}


def layer_weights(mod: dict, n_layers: int) -> np.ndarray:
    """(L,) layer weights of one 'layer weights' record (1 = kept). Index 0 is layer 1's
    part beyond the keypose skeleton, k the (k+1)-th layer. Uses a numeric ``weights``
    field when the report has one, else the ``layers`` text."""
    if isinstance(mod.get("weights"), (list, tuple)):
        w = np.ones(n_layers)
        got = np.asarray(mod["weights"], float)[:n_layers]
        w[:len(got)] = got
        return w
    w = np.ones(n_layers)
    for text in mod.get("layers", []):
        hit = _LAYER.fullmatch(str(text).strip())
        if hit is None:
            raise ValueError(f"unreadable layer record '{text}' (expected "
                             "'layer K x0.00' or 'layer 1 beyond the keyposes x0.00')")
        k = int(hit.group(1)) - 1
        if 0 <= k < n_layers:
            w[k] = float(hit.group(3))
    return w


# ------------------------------------------------------------------ measuring


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) inclusive frame ranges where ``mask`` holds."""
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def soles(motion, robot) -> dict:
    """side -> (F, 3) world sole position of the generated motion (pinocchio FK)."""
    frames = {s: robot.role_frame(f"{s}_foot") for s in ("left", "right")}
    got = robot.motion_frames(motion, list(frames.values()))
    return {s: got[f][0] for s, f in frames.items()}


@dataclass
class TempoTable:
    """Everything the page shows for one tempo (all measured or read from the report)."""
    tempo: float
    summary: dict
    steps: list[dict]
    squats: list[dict]
    segments: list[dict]            # upper-body layer weights per keypose segment
    upper_joints_slowed: dict       # joint -> {change_rad, keypose_error_rad}
    kinds: "OrderedDict[tuple, dict]"
    mod_keys: set
    problems: list[str]
    n_layers: int
    upper_joint_names: tuple
    keypose_upper_q: np.ndarray     # (K, N) upper-body joints at the keyposes (output)
    curves: dict = field(default_factory=dict)   # for the plot, normalised time axis
    lowered: dict = field(default_factory=dict)  # joint -> effort-limit lowering record


def tempo_table(generation, chor=None, tempo: float | None = None) -> TempoTable:
    """The tables of one Generation (``chor``: choreography_of(generation), given to
    share it between tempos)."""
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    from stylemotion.temporal import TimeWarp

    chor = chor if chor is not None else choreography_of(generation)
    report, motion, robot = generation.report, generation.motion, generation.robot
    s = float(report.get("tempo", tempo) if tempo is None else tempo)
    mods = list(report.get("modifications", []))
    rate = motion.rate_hz
    t = motion.times
    warp = TimeWarp.build(chor.keyposes_s, chor.duration_s, s)

    # ---- lower body: STEPs measured on the soles of the motion
    sole = soles(motion, robot)
    contact = motion.metadata.get("contact")
    if contact is None or len(contact) != motion.n_frames:
        contact = np.column_stack([sole[x][:, 2] < CONTACT_Z_M for x in ("left", "right")])
    by_task: dict = {}
    for m in mods:
        by_task.setdefault(str(m.get("task")), []).append(m)
    steps = []
    for side_k, side in enumerate(("left", "right")):
        runs = _runs(~np.asarray(contact)[:, side_k])
        used = set()
        for st in (x for x in chor.steps if x.foot == side):
            own = by_task.get(st.label, [])
            m3b = [m for m in own if m.get("phase") == "3b"]
            removed = any("removed" in str(m.get("what")) for m in m3b)
            alpha = 0.0 if removed else float(np.prod([amount_of(m) for m in m3b] or [1.0]))
            m3a = [m for m in own if m.get("phase") == "3a"]
            retime = float(np.prod([amount_of(m) for m in m3a] or [1.0]))
            moved = [m for m in own if m.get("phase") == "collision"]
            # the swing run nearest (in source time) to this STEP's source middle
            mid_src = 0.5 * (st.t0 + st.tf)
            best, best_d = None, np.inf
            for j, (a, b) in enumerate(runs):
                if j in used:
                    continue
                d = abs(float(warp.to_src(0.5 * (a + b) / rate)) - mid_src)
                if d < best_d:
                    best, best_d = j, d
            src_stride = float(np.linalg.norm(np.asarray(st.rf)[:2] - np.asarray(st.r0)[:2]))
            row = {"task": st.label, "index": st.index, "foot": side,
                   "source_t0_s": st.t0, "source_tf_s": st.tf,
                   "source_stride_m": src_stride, "source_height_m": float(st.height),
                   "alpha": alpha, "removed": removed, "passes_3b": len(m3b),
                   "retime": retime, "passes_3a": len(m3a), "collision_moves": len(moved),
                   "stride_m": 0.0, "height_m": 0.0, "swing_s": 0.0,
                   "phase1_swing_s": (st.tf - st.t0) / s, "lift_src_s": None}
            if best is not None and best_d < 0.5 * (st.tf - st.t0) + 0.25:
                used.add(best)
                a, b = runs[best]
                p = sole[side]
                before, after = max(a - 1, 0), min(b + 1, len(t) - 1)
                row.update(stride_m=float(np.linalg.norm(p[after, :2] - p[before, :2])),
                           height_m=float(p[a:b + 1, 2].max()),
                           swing_s=(after - before) / rate,
                           lift_src_s=float(warp.to_src(before / rate)))
            steps.append(row)
    steps.sort(key=lambda r: r["index"])

    # ---- middle body: SQUATs measured on the waist height
    z = motion.base_pos[:, 2]
    squats = []
    for q in chor.squats:
        own = by_task.get(q.label, [])
        a_out, b_out = float(warp.to_out(q.start_s)), float(warp.to_out(q.end_s))
        inside = (t >= a_out - 1e-9) & (t <= b_out + 1e-9)
        k = int(np.flatnonzero(inside)[np.argmin(z[inside])]) if inside.any() else 0
        depth = [amount_of(m) for m in own if m.get("what") == "depth"]
        period = [amount_of(m) for m in own if m.get("what") == "period"]
        squats.append({
            "task": q.label, "source_time_s": float(q.time_s),
            "source_depth_m": float(q.depth_m),
            "depth_m": float(chor.standing_height_m - z[k]) if inside.any() else 0.0,
            "bottom_src_s": float(warp.to_src(k / rate)),
            "depth_factor": float(np.prod(depth or [1.0])),
            "period_factor": float(np.prod(period or [1.0])),
            "removed": any(m.get("what") == "removed" for m in own),
            "passes": len(own)})
    dips = [m for m in mods if m.get("phase") == "middle"
            and str(m.get("task", "")).startswith("waist")]

    # ---- upper body: layer weights per keypose segment (Shiratori's attenuation)
    spline = chor.upper
    names = tuple(spline.joint_names)
    n_layers = int(spline.n_layers)
    n_seg = len(warp.tempi)
    weights = np.ones((n_seg, n_layers, len(names)))
    slowed = {}
    for m in mods:
        if m.get("phase") != "upper":
            continue
        hit = re.fullmatch(r"upper body segment (\d+)", str(m.get("task")))
        if hit and m.get("what") == "layer weights" and m.get("joint") in names:
            weights[int(hit.group(1)) - 1, :, names.index(m["joint"])] = layer_weights(
                m, n_layers)
        elif "time-local" in str(m.get("what")):
            joint = str(m.get("task")).replace("upper body ", "")
            slowed[joint] = {"change_rad": amount_of(m),
                             "keypose_error_rad": float(m.get("keypose_error_rad", np.nan))}
    segments = []
    for g in range(n_seg):
        w = weights[g]
        segments.append({"segment": g + 1, "source_s": (float(warp.src[g]), float(warp.src[g + 1])),
                         "mean_weight": w.mean(axis=1),     # (L,) over the upper joints
                         "joints": int((w < 1 - 1e-6).any(axis=0).sum())})

    # ---- keypose postures of the upper body (compared across tempos by the page)
    kp_out = np.asarray(report.get("keyposes_output_s", warp.keyposes_out), float)
    kp_frames = np.clip(np.round(kp_out * rate).astype(int), 0, motion.n_frames - 1)
    cols = [motion.joint_names.index(n) for n in names]
    keypose_q = motion.q[np.ix_(kp_frames, cols)]

    # ---- bounds, measured on the motion (angle / speed by the limit objects; ZMP and
    # leg distance as the report measured them on the same motion: multibody ZMP
    # against the support polygon, pinocchio capsule distances)
    kp_src = np.asarray(report.get("keyposes_source_s", []), float)
    kp_err = (float(np.abs(kp_out - kp_src / s).max()) * rate if len(kp_src) else 0.0)
    zmp_hist = list(report.get("zmp_filter_rms_m", []))
    summary = {
        "tempo": s, "duration_s": motion.duration_s, "frames": motion.n_frames,
        "max_angle_ratio": AngleLimit().max_ratio(motion, robot),
        "angle_bound": float(report.get("angle_bound", np.nan)),
        "max_velocity_ratio": SpeedLimit().max_ratio(motion, robot),
        "velocity_bound": float(report.get("velocity_bound", np.nan)),
        "zmp_min_margin_m": float(report.get("zmp_min_margin_m", np.nan)),
        "min_leg_distance_m": float(report.get("min_leg_distance_m", np.nan)),
        "max_sole_slide_mps": float(report.get("max_sole_slide_mps", np.nan)),
        "zmp_filter_passes": len(zmp_hist),
        "zmp_filter_rms_m": zmp_hist,
        "iterations": int(report.get("iterations", 0)),
        "loop_stopped": report.get("loop_stopped"),
        "faults": len(report.get("faults", [])),
        "keypose_error_frames": kp_err,
        "modifications": len(mods),
        "waist_dips": [(str(m["task"]), amount_of(m)) for m in dips],
        "steps_retimed": sum(r["passes_3a"] > 0 for r in steps),
        "steps_shrunk": sum(r["passes_3b"] > 0 and not r["removed"] for r in steps),
        "steps_removed": sum(r["removed"] for r in steps),
        "squats_changed": sum(r["passes"] > 0 for r in squats),
    }

    # ---- curves for the plot on the normalised axis (output time x tempo = source
    # time between keyposes: the warp's inverse)
    arm = [n for n in names if n.startswith("arm_")]
    curves = {"t_norm": warp.to_src(t),
              "swing_height_m": np.maximum(sole["left"][:, 2], sole["right"][:, 2]),
              "waist_height_m": z.copy(),
              "upper_q": {n: motion.q[:, motion.joint_names.index(n)].copy() for n in arm}}
    return TempoTable(tempo=s, summary=summary, steps=steps, squats=squats,
                      segments=segments, upper_joints_slowed=slowed,
                      kinds=modification_kinds(mods), mod_keys=modification_keys(mods),
                      problems=modification_problems(mods), n_layers=n_layers,
                      upper_joint_names=names, keypose_upper_q=keypose_q, curves=curves,
                      lowered={m["task"].replace("upper body ", ""): m for m in mods
                               if "effort limit" in str(m.get("what", ""))})


def keypose_rms_rad(table: TempoTable, reference: TempoTable) -> float:
    """RMS over keyposes and upper-body joints of the posture difference to ``reference``."""
    a, b = table.keypose_upper_q, reference.keypose_upper_q
    n = min(len(a), len(b))
    return float(np.sqrt(np.mean((a[:n] - b[:n]) ** 2))) if n else 0.0


def new_modifications(table: TempoTable, reference: TempoTable) -> set:
    """(task, phase, what) recorded at ``table``'s tempo and not at ``reference``'s."""
    return table.mod_keys - reference.mod_keys


# ------------------------------------------------------------------ the figure


def arm_joint_to_plot(tables: list[TempoTable]) -> str:
    """The arm joint whose trajectory (normalised time) the fastest tempo changes most."""
    ref, fast = tables[0], tables[-1]
    best, best_v = None, -1.0
    for name, q in fast.curves["upper_q"].items():
        q_ref = np.interp(fast.curves["t_norm"], ref.curves["t_norm"], ref.curves["upper_q"][name])
        v = float(np.sqrt(np.mean((q - q_ref) ** 2)))
        if v > best_v:
            best, best_v = name, v
    return best


def plot(tables: list[TempoTable], keyposes_src, path: Path, source=None, width: int = 1500):
    """Three stacked panels on the normalised time axis, written as PNG with
    pyqtgraph's exporter (offscreen Qt). ``source``: (t, waist z, {joint: q}) of the
    retargeted capture at its own tempo, drawn grey."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    import pyqtgraph as pg
    import pyqtgraph.exporters  # noqa: F401  (registers ImageExporter)

    app = pg.mkQApp()
    pg.setConfigOptions(antialias=True, background="w", foreground="k")
    colours = [(31, 119, 180), (255, 127, 14), (214, 39, 40), (44, 160, 44)]
    joint = arm_joint_to_plot(tables)
    layout = pg.GraphicsLayoutWidget()
    layout.resize(width, 900)
    panels = [("swing_height_m", "swing foot height (cm)", 100.0),
              ("waist_height_m", "waist height (cm)", 100.0),
              (joint, joint.replace("_joint", "") + " (deg)", 180.0 / np.pi)]
    duration = float(max(t.curves["t_norm"][-1] for t in tables))
    first = None
    for row, (key, label, unit) in enumerate(panels):
        p = layout.addPlot(row=row, col=0)
        p.showGrid(x=True, y=True, alpha=0.25)
        p.setLabel("left", label)
        p.getAxis("left").setWidth(80)     # the three panels' plot areas line up
        p.setXRange(0.0, duration, padding=0.01)
        if first is None:
            first = p
            p.setTitle("Sample folk dance on TALOS: the three tempos on source time "
                       "(output time x tempo); dashed lines: keyposes")
            legend = p.addLegend(offset=(10, 5), labelTextSize="11pt", colCount=4)
            top = max(float(t.curves["swing_height_m"].max()) for t in tables) * unit
            p.setYRange(-0.05 * top, 1.9 * top, padding=0)    # room for the legend
        else:
            p.setXLink(first)
        if source is not None and row > 0:
            ts, zs, qs = source
            y = zs if row == 1 else qs[joint]
            p.plot(ts, y * unit, pen=pg.mkPen((150, 150, 150), width=1.5),
                   name=None if row else "retargeted capture")
        for k, tab in enumerate(tables):
            y = tab.curves["upper_q"][key] if row == 2 else tab.curves[key]
            curve = p.plot(tab.curves["t_norm"], y * unit,
                           pen=pg.mkPen(colours[k % len(colours)], width=2))
            if row == 0:
                legend.addItem(curve, f"tempo {tab.tempo:.1f}")
        for kt in keyposes_src:
            p.addItem(pg.InfiniteLine(pos=float(kt), angle=90,
                                      pen=pg.mkPen((120, 120, 120), width=1,
                                                   style=pg.QtCore.Qt.PenStyle.DashLine)))
        if row == 2:
            p.setLabel("bottom", "source time (s) = output time x tempo")
            p.getAxis("bottom").setHeight(45)
    if source is not None:
        legend.addItem(pg.PlotDataItem(pen=pg.mkPen((150, 150, 150), width=1.5)),
                       "retargeted capture (tempo 1, before scaling)")
    # lay the scene out (offscreen, the widget is never shown) before rendering it
    layout.show()
    for _ in range(3):
        app.processEvents()
    exporter = pg.exporters.ImageExporter(layout.ci)
    exporter.parameters()["width"] = width
    path.parent.mkdir(parents=True, exist_ok=True)
    exporter.export(str(path))
    return joint


# ------------------------------------------------------------------ the page


def _f(x, digits=2):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{digits}f}"


def _cm(x):
    return _f(100.0 * x, 1)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _prose(tables: list[TempoTable], baseline: dict) -> list[str]:
    """Per tempo, what gave way in the feet, the waist and the arms (from the tables)."""
    ref = tables[0]
    out = []
    for tab in tables:
        s, m = tab.tempo, tab.summary
        feet = []
        if m["steps_retimed"]:
            longest = max(r["retime"] for r in tab.steps if r["passes_3a"])
            feet.append(f"{m['steps_retimed']} of {len(tab.steps)} STEPs take longer in the "
                        f"air (Phase 3a, up to x{longest:.2f}), the STANDs of their keypose "
                        "group giving the time")
        if m["steps_shrunk"]:
            alphas = [r["alpha"] for r in tab.steps if r["passes_3b"] and not r["removed"]]
            feet.append(f"{m['steps_shrunk']} STEPs are shorter and lower (Phase 3b, down to "
                        f"x{min(alphas):.2f})")
        if m["steps_removed"]:
            feet.append(f"{m['steps_removed']} STEPs are dropped (the foot stays down)")
        if not (m["steps_shrunk"] or m["steps_removed"]):
            feet.append("every stride and swing height is kept (no Phase 3b)")
        waist = []
        if m["squats_changed"]:
            waist.append(f"{m['squats_changed']} of {len(tab.squats)} SQUATs are shallower, "
                         "longer or removed")
        elif tab.squats:
            off = max(abs(r["depth_m"] - r["source_depth_m"]) for r in tab.squats)
            waist.append(f"all {len(tab.squats)} SQUATs keep their depth"
                         + (f" (within {100 * off:.1f} cm)" if off >= 5e-4 else ""))
        if m["waist_dips"]:
            waist.append(f"the waist dips by up to {100 * max(a for _, a in m['waist_dips']):.1f} cm "
                         f"in {len(m['waist_dips'])} place(s) to keep the feet within reach")
        slowed = {j: v for j, v in tab.upper_joints_slowed.items()
                  if (v["change_rad"] or 0.0) >= SLOWED_RAD}
        n_att = sum(seg["joints"] for seg in tab.segments)
        arms = [f"fine detail removed in {n_att} of "
                f"{len(tab.segments) * len(tab.upper_joint_names)} joint-segments"]
        if slowed:
            worst = max(slowed, key=lambda j: slowed[j]["keypose_error_rad"])
            arms.append(f"{len(slowed)} joints slowed so that they reach some keyposes short "
                        f"(worst {slowed[worst]['keypose_error_rad']:.2f} rad, "
                        f"{worst.replace('_joint', '')})")
        from stylemotion.temporal.effort import EFFORT_FRACTION
        over = {j: r for j, r in tab.lowered.items()
                if r.get("torque_ratio_before", 0) > EFFORT_FRACTION}
        if over:
            worst = max(over, key=lambda j: over[j]["torque_ratio_before"])
            carried = len(tab.lowered) - len(over)
            arms.append(f"{len(over)} joints lowered towards the default posture, with the "
                        f"{carried} joints they carry, because holding the pose needs more "
                        f"than {EFFORT_FRACTION:.0%} of their motors' torque "
                        f"(worst {worst.replace('_joint', '')}: gravity torque "
                        f"{over[worst]['torque_ratio_before']:.2f} of its effort limit, "
                        f"{over[worst]['torque_ratio_after']:.2f} after; lowered by "
                        f"{over[worst].get('mean_by', over[worst]['by']):.2f} of the way "
                        "on average)")
        if tab is not ref:
            arms.append(f"keypose postures {keypose_rms_rad(tab, ref):.3f} rad RMS from "
                        f"tempo {ref.tempo:.1f}'s")
        line = [f"- **Tempo {s:.1f}** ({m['duration_s']:.1f} s, {m['faults']} faults left)",
                "  - feet: " + "; ".join(feet) + ".",
                "  - waist: " + "; ".join(waist) + ".",
                "  - arms and head: " + "; ".join(arms) + "."]
        if s in baseline:
            line.append(f"  - a plain time stretch (the proportional baseline) would drive "
                        f"the joints to {baseline[s]:.2f} of their speed limits "
                        f"(bound {m['velocity_bound']:.2f}).")
        out += line
    return ["Why: a faster tempo leaves each movement less time, so joints "
            "would have to move faster than their speed bound. The method first gives a "
            "STEP more of its keypose group's time (keyposes stay on the beat), then shrinks "
            "it; it lowers the waist only where a foot would be out of reach; and it drops "
            "the finest layers of the arm movement first, keeping the keypose postures as "
            "long as the keypose-to-keypose movement itself is slow enough.", ""] + out


def render_markdown(tables: list[TempoTable], figure: str | None, joint: str | None,
                    baseline: dict | None = None, robot: str = "TALOS") -> str:
    baseline = baseline or {}
    ref = tables[0]
    head = [f"{t.tempo:.1f}" for t in tables]
    md = ["# What the tempo changes: the sample dance at " + ", ".join(head),
          "",
          f"The bundled sample (`projects/folk_dance.smproj`, a synthetic folk dance) generated "
          f"on {robot} at tempo " + ", ".join(head) + " with the thesis method (`stylemotion "
          "generate ... --tempo S`). A choreographer asks for a faster dance; the robot keeps "
          "every keypose on its beat and stays inside its joint band, its speed bound, its "
          "balance and clear of its own legs. What gives, in this order: the timing of each "
          "STEP inside its keypose group, then its stride and height, then the SQUAT depth "
          "and period, and in the upper body the finest detail of the arm movement. "
          "Everything below is generated by this command from the run's report and the "
          "motion itself (no number on this page is typed by hand):",
          "", "```", COMMAND, "```", "",
          "## What the method gave up", ""]
    md += _prose(tables, baseline)
    md += ["", "## Bounds, measured on the generated motion", ""]
    rows = [
        ["duration (s)"] + [_f(t.summary["duration_s"], 2) for t in tables],
        ["max angle ratio (bound " + _f(ref.summary["angle_bound"]) + ")"]
        + [_f(t.summary["max_angle_ratio"], 3) for t in tables],
        ["max speed ratio (bound " + _f(ref.summary["velocity_bound"]) + ")"]
        + [_f(t.summary["max_velocity_ratio"], 3) for t in tables],
        ["ZMP min margin in the support polygon (mm)"]
        + [_f(1000 * t.summary["zmp_min_margin_m"], 2) for t in tables],
        ["min leg capsule distance (cm)"] + [_cm(t.summary["min_leg_distance_m"]) for t in tables],
        ["fastest sole flat within 5 mm of the floor (m/s; 0.05 is a slide)"]
        + [_f(t.summary["max_sole_slide_mps"], 3) for t in tables],
        ["keypose timing error (frames)"] + [_f(t.summary["keypose_error_frames"], 2) for t in tables],
        ["upper-body keypose posture vs tempo " + f"{ref.tempo:.1f}" + " (rad RMS)"]
        + [_f(keypose_rms_rad(t, ref), 3) for t in tables],
        ["faults left"] + [str(t.summary["faults"]) for t in tables],
        ["inspector iterations"] + [str(t.summary["iterations"]) for t in tables],
        ["ZMP filter passes (RMS error, mm)"]
        + [f"{t.summary['zmp_filter_passes']} (" + ", ".join(
            f"{1000 * v:.2f}" for v in t.summary["zmp_filter_rms_m"]) + ")" for t in tables],
        ["loop stopped early"] + [str(t.summary["loop_stopped"] or "no") for t in tables],
        ["modifications recorded"] + [str(t.summary["modifications"]) for t in tables],
    ]
    if baseline:
        rows.append(["proportional baseline: max speed ratio"]
                    + [_f(baseline.get(t.tempo), 3) for t in tables])
    md += [_table(["", *(f"tempo {h}" for h in head)], rows), "",
           "Angle and speed ratios are measured by the limit objects on the motion; the ZMP "
           "margin comes from the multibody dynamics of the motion against the soles in "
           "contact, and the leg distance from the seven leg capsule pairs (both as the "
           "generate report measures them).", ""]
    if figure:
        md += ["## The three tempos on one time axis", "",
               f"![swing foot height, waist height and {joint} at each tempo]({figure})", "",
               "Output time x tempo is source time between keyposes, so a pure time stretch "
               "would draw the three curves on top of each other. Where they part, the method "
               "changed something: a STEP re-timed inside its group lifts off earlier or lands "
               "later (top), a SQUAT made shallower or a waist dip for reach shows in the "
               f"middle, and the arm ({joint}, the arm joint the fastest tempo changes most) "
               "loses its finest layers and is slowed where the keypose-to-keypose movement "
               "is too fast (bottom). Grey: the retargeted capture before scaling.", ""]
    # ---- STEPs
    md += ["## STEPs: stride, swing height, timing", "",
           "Stride and swing height are measured on the soles of the motion; alpha is the "
           "Phase 3b scale (eq. 3.3-3.4; 1 = untouched); 3a is the product of the re-timing "
           "factors of the STEP's duration (the number of inspector passes in brackets); "
           "swing is the time the foot is in the air in the output, next to the Phase 1 "
           "time (source duration / tempo).", ""]
    header = ["STEP", "source stride / height (cm)"]
    for t in tables:
        header += [f"{t.tempo:.1f}: stride / height (cm)", f"{t.tempo:.1f}: alpha", f"{t.tempo:.1f}: 3a",
                   f"{t.tempo:.1f}: swing / Phase 1 (s)"]
    rows = []
    for k, r0 in enumerate(ref.steps):
        row = [r0["task"], f"{_cm(r0['source_stride_m'])} / {_cm(r0['source_height_m'])}"]
        for t in tables:
            r = t.steps[k]
            row += [("removed" if r["removed"] else f"{_cm(r['stride_m'])} / {_cm(r['height_m'])}"),
                    _f(r["alpha"]),
                    (f"x{r['retime']:.2f} ({r['passes_3a']})" if r["passes_3a"] else "–"),
                    f"{_f(r['swing_s'])} / {_f(r['phase1_swing_s'])}"]
        rows.append(row)
    md += [_table(header, rows), ""]
    # ---- SQUATs
    md += ["## SQUATs: depth, period, removal", "",
           "Depth is measured on the waist height of the motion (standing height minus the "
           "lowest waist in the SQUAT's span, so a waist dip for reach adds to it); the "
           "factors are the SQUAT refinements the report recorded (depth, period; 1 = none); "
           "the bottom is given in source time (output x tempo).", ""]
    header = ["SQUAT", "source depth (cm) at (s)"]
    for t in tables:
        header += [f"{t.tempo:.1f}: depth (cm)", f"{t.tempo:.1f}: depth x / period x",
                   f"{t.tempo:.1f}: bottom (s)"]
    rows = []
    for k, q0 in enumerate(ref.squats):
        row = [q0["task"], f"{_cm(q0['source_depth_m'])} at {_f(q0['source_time_s'])}"]
        for t in tables:
            q = t.squats[k]
            row += [("removed" if q["removed"] else _cm(q["depth_m"])),
                    f"{_f(q['depth_factor'])} / {_f(q['period_factor'])}",
                    _f(q["bottom_src_s"])]
        rows.append(row)
    md += [_table(header, rows), ""]
    dips = [(t.tempo, d) for t in tables for d in t.summary["waist_dips"]]
    if dips:
        md += ["Waist lowered so that the feet stay in reach (middle body): "
               + "; ".join(f"tempo {s:.1f}: {task} by {100 * a:.1f} cm" for s, (task, a) in dips)
               + ".", ""]
    # ---- upper body
    L = ref.n_layers
    md += ["## Upper body: layers attenuated per keypose segment", "",
           f"Shiratori's attenuation weighs the {L} layers of the hierarchical B-splines, the "
           "finest (layer "
           f"{L}) first; L1* is the part of the coarsest layer beyond the keypose skeleton, "
           "taken last, so keypose postures are kept. Each cell lists the layers whose mean "
           f"weight over the {len(ref.upper_joint_names)} upper-body joints is below 1 "
           "(1 = kept, 0 = removed), and how many joints lost anything.", ""]

    def cell(seg):
        w = seg["mean_weight"]
        parts = [f"{'L1*' if k == 0 else f'L{k + 1}'} {w[k]:.2f}"
                 for k in range(L - 1, -1, -1) if w[k] < 1 - 5e-3]
        return ("–" if not parts else " · ".join(parts) + f" ({seg['joints']} j)")

    rows = []
    for g, seg0 in enumerate(ref.segments):
        a, b = seg0["source_s"]
        rows.append([f"{seg0['segment']} ({a:.1f}-{b:.1f} s)"]
                    + [cell(t.segments[g]) for t in tables])
    md += [_table(["segment (source time)", *(f"tempo {h}" for h in head)], rows), ""]
    joints = sorted({j for t in tables for j in t.upper_joints_slowed},
                    key=lambda j: ref.upper_joint_names.index(j) if j in ref.upper_joint_names else 99)
    if joints:
        md += ["Where even the keypose-to-keypose movement of a joint is faster than its "
               "speed bound allows at the new tempo, the joint is slowed locally and arrives "
               "as close to the keypose as it can; the largest change of the angle and the "
               "largest miss at a keypose (rad):", ""]
        rows = [[j] + [(lambda v: "–" if v is None else
                        f"{_f(v['change_rad'])} / {_f(v['keypose_error_rad'])}")(
                            t.upper_joints_slowed.get(j)) for t in tables] for j in joints]
        md += [_table(["joint", *(f"tempo {h}: change / keypose miss" for h in head)], rows), ""]
    # ---- all modifications by kind
    md += ["## Every modification, by kind", "",
           "Count of records in the report's `modifications` (task, phase, amount), with the "
           "range of the amounts (factors, metres, counts as the record has them).", ""]
    keys = list(OrderedDict.fromkeys(k for t in tables for k in t.kinds))
    rows = []
    for key in keys:
        row = [key[0], key[1]]
        for t in tables:
            e = t.kinds.get(key)
            row.append("–" if e is None else
                       f"{e['count']} ({len(e['tasks'])} tasks, {_f(e['min'], 3)}–{_f(e['max'], 3)})")
        rows.append(row)
    md += [_table(["phase", "what", *(f"tempo {h}" for h in head)], rows), ""]
    return "\n".join(md) + "\n"


# ------------------------------------------------------------------ main


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs",
                        help="folder for tempo_changes.md and tempo_changes.png")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the proportional baseline row")
    args = parser.parse_args(argv)
    project = load_sample()
    gens = {s: generate_at(project, s) for s in TEMPOS}
    chor = choreography_of(gens[TEMPOS[0]])
    tables = [tempo_table(gens[s], chor, s) for s in TEMPOS]
    baseline = {}
    if not args.no_baseline:
        for s in TEMPOS:
            baseline[s] = float(generate_at(project, s, method="proportional")
                                .report["max_velocity_ratio"])
    problems = [p for t in tables for p in t.problems]
    for p in problems:
        print("modification without task/phase/amount:", p, file=sys.stderr)
    src = gens[TEMPOS[0]].source_motion
    source = (src.times, src.base_pos[:, 2],
              {n: src.q[:, src.joint_names.index(n)] for n in tables[0].curves["upper_q"]})
    png = args.out / "tempo_changes.png"
    joint = plot(tables, chor.keyposes_s, png, source=source)
    md = render_markdown(tables, png.name, joint, baseline,
                         robot=str(gens[TEMPOS[0]].report.get("robot", "talos")).upper())
    (args.out / "tempo_changes.md").write_text(md, encoding="utf-8")
    print(f"wrote {args.out / 'tempo_changes.md'} and {png}")
    for t in tables:
        m = t.summary
        print(f"tempo {t.tempo:.1f}: speed ratio {m['max_velocity_ratio']:.3f}, angle ratio "
              f"{m['max_angle_ratio']:.3f}, ZMP margin {1000 * m['zmp_min_margin_m']:.2f} mm, "
              f"leg distance {100 * m['min_leg_distance_m']:.1f} cm, "
              f"{m['modifications']} modifications")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
