"""The suture commands as a user calls them: exit codes, one-line errors, JSON, no partial output."""

from __future__ import annotations

import json
import shutil

import pytest
from click.testing import CliRunner

from cli.common import run_guarded
from cli.main import isur


def _run(capsys, *args):
    rc = run_guarded(isur, list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_plan_suture_writes_plan_overlay_report(pads, tmp_path):
    out = tmp_path / "plan"
    r = CliRunner().invoke(isur, ["plan", "suture", str(pads["curved"][1]), "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert sorted(p.name for p in out.iterdir()) == ["overlay.png", "report.md", "suture_plan.json"]
    plan = json.loads((out / "suture_plan.json").read_text())
    assert plan["frame"] == "left_camera" and plan["units"] == "mm"
    assert summary["stitches"] == len(plan["stitches"]) == len(pads["curved"][0].truth.stitches)
    for s in plan["stitches"]:
        assert set(s) >= {"index", "station_cam_mm", "left_cam_mm", "right_cam_mm", "left_px", "right_px"}


def test_after_stitch_from_the_command_line(pads, tmp_path, capsys):
    first = tmp_path / "first"
    assert _run(capsys, "plan", "suture", str(pads["straight"][1]), "--out", str(first))[0] == 0
    rc, out, err = _run(capsys, "plan", "suture", str(pads["straight"][1]), "--out", str(tmp_path / "again"),
                        "--after-stitch", "2", "--previous", str(first / "suture_plan.json"), "--json")
    assert rc == 0, err
    plan = json.loads((tmp_path / "again" / "suture_plan.json").read_text())
    assert plan["after_stitch"] == 2 and [s["fixed"] for s in plan["stitches"][:3]] == [True, True, False]
    assert json.loads(out)["kept"] == 2


def _bad_calibration(folder, tmp_path):
    case = tmp_path / "case"
    shutil.copytree(folder, case)
    data = json.loads((case / "calib.json").read_text())
    data["R"] = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]
    (case / "calib.json").write_text(json.dumps(data))
    return case


def _swapped(folder, tmp_path):
    case = tmp_path / "case"
    shutil.copytree(folder, case)
    (case / "left.png").rename(case / "tmp.png")
    (case / "right.png").rename(case / "left.png")
    (case / "tmp.png").rename(case / "right.png")
    return case


@pytest.mark.parametrize("make, message", [
    (_bad_calibration, "calib.json: R: R is not a rotation"),
    (_swapped, "the left and right images appear to be swapped"),
    (lambda folder, tmp: tmp / "missing", "missing: case folder or case.yaml not found"),
])
def test_bad_input_is_one_line_exit_2_no_output(pads, tmp_path, capsys, make, message):
    case = make(pads["irregular"][1], tmp_path)
    rc, out, err = _run(capsys, "plan", "suture", str(case), "--out", str(tmp_path / "o"))
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("isur: error: ") and message in lines[0], err
    assert not (tmp_path / "o").exists()
    assert "Traceback" not in err


def test_no_wound_exit_code_and_message(pads, tmp_path, capsys):
    rc, _out, err = _run(capsys, "plan", "suture", str(pads["blank"][1]), "--out", str(tmp_path / "o"))
    assert rc == 2 and "left.png: no wound found" in err and not (tmp_path / "o").exists()


def test_after_stitch_needs_previous(pads, tmp_path, capsys):
    rc, _out, err = _run(capsys, "plan", "suture", str(pads["straight"][1]), "--out", str(tmp_path / "o"), "--after-stitch", "1")
    assert rc == 2 and "--after-stitch needs --previous" in err


def test_refuses_non_empty_output_without_force(pads, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    rc, _out, err = _run(capsys, "plan", "suture", str(pads["straight"][1]), "--out", str(out))
    assert rc == 2 and "not empty" in err and sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_make_suture_pads_is_deterministic(tmp_path, capsys):
    args = ["datasets", "make-suture-pads", "--size", "320x240", "--kinds", "straight,blank", "--json"]
    rc, out, err = _run(capsys, *args, "--out", str(tmp_path / "a"))
    assert rc == 0, err
    rows = json.loads(out)["pads"]
    assert [r["name"] for r in rows] == ["straight-00", "blank-00"] and rows[1]["stitches"] == 0
    assert _run(capsys, *args, "--out", str(tmp_path / "b"))[0] == 0
    for name in ("straight-00/left.png", "straight-00/right.png", "straight-00/truth.json", "blank-00/calib.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert json.loads((tmp_path / "a" / "straight-00" / "truth.json").read_text())["wound"]["kind"] == "straight"


@pytest.mark.parametrize("args, message", [
    (["--kinds", "zigzag"], "unknown kind(s) zigzag"),
    (["--size", "big"], "expected WIDTHxHEIGHT"),
])
def test_make_suture_pads_bad_options(tmp_path, capsys, args, message):
    rc, _out, err = _run(capsys, "datasets", "make-suture-pads", "--out", str(tmp_path / "o"), *args)
    assert rc == 2 and message in err and not (tmp_path / "o").exists()


def test_make_suture_pads_after_stitch_variant(tmp_path, capsys):
    rc, out, err = _run(capsys, "datasets", "make-suture-pads", "--out", str(tmp_path / "p"), "--size", "320x240",
                        "--kinds", "curved", "--after-stitch", "2", "--json")
    assert rc == 0, err
    rows = {r["name"]: r for r in json.loads(out)["pads"]}
    assert set(rows) == {"curved-00", "curved-00-after-2"}
    assert rows["curved-00-after-2"]["closed_mm"] == 5.0 and rows["curved-00"]["closed_mm"] == 0.0
    before = json.loads((tmp_path / "p" / "curved-00" / "truth.json").read_text())
    after = json.loads((tmp_path / "p" / "curved-00-after-2" / "truth.json").read_text())
    assert before["wound"]["axis_cam_mm"] == after["wound"]["axis_cam_mm"]  # same wound, same place
    assert after["wound"]["mean_width_mm"] < before["wound"]["mean_width_mm"]
