"""`stylemotion info`: the figures it prints, and exit status 2 on broken captures."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import BANDAI_DANCE, C3D_DIR, ROOT, need_shared
from stylemotion.cli import main


def run_json(capsys, *args):
    assert main(["info", "--json", *map(str, args)]) == 0
    return json.loads(capsys.readouterr().out)


def test_info_json_for_the_bandai_dance(capsys):
    info = run_json(capsys, need_shared(BANDAI_DANCE))
    assert info["source_frames"] == 1901
    assert info["source_rate_hz"] == pytest.approx(30.0)
    assert info["rate_hz"] == 120.0 and info["frames"] == 7601
    assert info["duration_s"] == pytest.approx(63.333, abs=0.01)
    assert info["units"] == "cm" and info["up_axis"] == "y"
    assert info["joint_map"]["pelvis"] == "Hips" and len(info["joint_map"]) == 21
    assert 1.5 <= info["height_m"] <= 1.9
    assert info["gaps_filled"] == []


def test_info_text_and_overrides(capsys):
    dance = need_shared(BANDAI_DANCE)
    assert main(["info", str(dance)]) == 0
    out = capsys.readouterr().out
    assert "7601 at 120 Hz" in out and "1901 at 30 Hz" in out and "UpperArm_L" in out
    info = run_json(capsys, dance, "--units", "mm", "--up-axis", "y")
    assert info["units"] == "mm" and info["height_m"] < 0.5   # vs about 1.6 in cm


def test_info_json_for_a_c3d_with_gaps(capsys):
    info = run_json(capsys, need_shared(C3D_DIR / "BTS.c3d"))
    assert info["source_rate_hz"] == 100.0 and info["units"] == "mm"
    assert len(info["gaps_filled"]) > 0 and {"marker", "start_frame", "frames"} <= set(info["gaps_filled"][0])
    assert info["frames"] == pytest.approx(info["duration_s"] * 120 + 1, abs=1)


def _bvh_lines():
    return need_shared(BANDAI_DANCE).read_text().splitlines()


def corrupt_bvh(kind: str, folder: Path) -> tuple[Path, str]:
    lines = _bvh_lines()
    motion = lines.index("MOTION")
    if kind == "truncated":
        lines = lines[: motion + 500]
        lines[-1] = " ".join(lines[-1].split()[:40])
        expect = "truncated"
    elif kind == "channels":
        # One joint loses a channel in the hierarchy: every frame has too many values.
        k = next(i for i, line in enumerate(lines) if "CHANNELS 6" in line and i > 10)
        lines[k] = lines[k].replace("CHANNELS 6 Xposition", "CHANNELS 5")
        expect = "do not match"
    else:
        row = lines[motion + 100].split()
        row[17] = "nan"
        lines[motion + 100] = " ".join(row)
        expect = "non-finite"
    path = folder / f"{kind}.bvh"
    path.write_text("\n".join(lines) + "\n")
    return path, expect


@pytest.mark.parametrize("kind", ["truncated", "channels", "nan"])
def test_corrupted_bvh_exits_with_status_2_and_names_file_and_line(tmp_path, capsys, kind):
    path, expect = corrupt_bvh(kind, tmp_path)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and expect in err and "line " in err
    assert "Traceback" not in err


def corrupt_c3d(kind: str, folder: Path) -> tuple[Path, str]:
    data = bytearray(need_shared(C3D_DIR / "Qualisys.c3d").read_bytes())
    if kind == "truncated":
        data = data[: len(data) * 2 // 3]
        expect = "truncated"
    elif kind == "channels":
        data[2:4] = (54).to_bytes(2, "little")     # header marker count != POINT:USED
        expect = "POINT:USED"
    else:
        import ezc3d
        c3d = ezc3d.c3d(str(C3D_DIR / "Qualisys.c3d"))
        pts = c3d["data"]["points"]
        pts[:3, c3d["parameters"]["POINT"]["LABELS"]["value"].index("L_TAM")] = np.nan
        c3d["data"]["points"] = pts
        path = folder / "nan.c3d"
        c3d.write(str(path))
        return path, "never visible"
    path = folder / f"{kind}.c3d"
    path.write_bytes(bytes(data))
    return path, expect


@pytest.mark.parametrize("kind", ["truncated", "channels", "nan"])
def test_corrupted_c3d_exits_with_status_2(tmp_path, capsys, kind):
    path, expect = corrupt_c3d(kind, tmp_path)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and expect in err


def test_installed_command_exits_2_on_a_truncated_file(tmp_path):
    path, _ = corrupt_bvh("truncated", tmp_path)
    exe = ROOT / ".venv" / "bin" / "stylemotion"
    command = [str(exe)] if exe.exists() else [sys.executable, "-m", "stylemotion"]
    done = subprocess.run(command + ["info", str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "truncated" in done.stderr and "Traceback" not in done.stderr
    assert done.stdout == ""


# ---------------------------------------------------------------- notes on what was read

def test_info_notes_ignored_extra_frame_lines(tmp_path, capsys):
    from test_capture_bvh import write_bvh
    path = tmp_path / "extra.bvh"
    write_bvh(path, up="y", scale=100.0, order="ZXY", frames=40)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines + lines[-5:]) + "\n")
    info = run_json(capsys, path)
    assert info["source_frames"] == 40 and info["ignored_extra_frame_lines"] == 5
    assert any("5 motion lines after the 40 frames" in n for n in info["notes"])
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "note         5 motion lines after the 40 frames" in out


def test_info_notes_c3d_units_read_from_the_body_size(tmp_path, capsys):
    import ezc3d
    c3d = ezc3d.c3d(str(need_shared(C3D_DIR / "Qualisys.c3d")))
    pts = c3d["data"]["points"]
    pts[:3] /= 1000.0                      # metres, still labelled mm
    c3d["data"]["points"] = pts
    path = tmp_path / "metres_as_mm.c3d"
    c3d.write(str(path))
    info = run_json(capsys, path)
    assert info["units"] == "m" and info["units_declared"] == "mm"
    assert info["units_from"] == "body size" and 1.5 < info["height_m"] < 1.6
    assert any("POINT:UNITS says mm" in n for n in info["notes"])
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "units        m (POINT:UNITS says mm; read from the body size)" in out
    assert "height       1.5" in out
    assert "note         POINT:UNITS says mm" in out


def test_info_warns_about_an_implausible_height(tmp_path, capsys):
    from test_capture_bvh import write_bvh
    path = tmp_path / "resty_motionz.bvh"
    write_bvh(path, up="y", scale=1.0, order="XYZ", motion_z_up=True)
    # read y-up (its rest pose's axis, not its motion's), the performer lies down
    info = run_json(capsys, path, "--up-axis", "y")
    assert info["height_m"] < 0.8 and "--up-axis" in info["height_warning"]
    assert info["height_warning"] in info["notes"]
    assert main(["info", str(path), "--up-axis", "y"]) == 0
    out = capsys.readouterr().out
    assert f"warning      the performer is {info['height_m']:.2f} m tall" in out
    assert main(["info", str(path)]) == 0          # detected: z, from the motion
    assert "warning" not in capsys.readouterr().out


def test_info_c3d_with_one_frame_exits_2_saying_so(tmp_path, capsys):
    from test_capture_c3d import first_frame_only
    path = first_frame_only(tmp_path)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "only one frame" in err and "max_gap_s" not in err
