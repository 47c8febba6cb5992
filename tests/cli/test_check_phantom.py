"""Hand-made plans on the bundled thesis phantom: a good one passes, one through a rib fails
with the named clearance check (exit 4)."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from cli.main import isur

ROOT = Path(__file__).resolve().parents[2]
CASE = ROOT / "datasets" / "phantoms" / "kidney_box_t1"
PLANS = ROOT / "tests" / "data" / "phantom_plans"


def _check(plan: Path):
    return CliRunner().invoke(isur, ["check", "plan", str(plan), "--case", str(CASE), "--json"])


def test_good_hand_made_plan_passes():
    r = _check(PLANS / "kidney_box_t1_good.json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["ok"] and out["violations"] == []
    assert out["metrics"]["tumor_coverage"] == 1.0
    assert all(v > 5.0 for v in out["metrics"]["min_clearance_mm"].values())


def test_needle_through_rib_fails_with_named_check():
    r = _check(PLANS / "kidney_box_t1_through_rib.json")
    assert r.exit_code == 4, r.output
    out = json.loads(r.output)
    assert "clearance:rib_12" in out["violations"]
    assert out["metrics"]["min_clearance_mm"]["rib_12"] < 0


def test_check_case_on_every_phantom():
    for case in sorted((ROOT / "datasets" / "phantoms").glob("*/case.yaml")):
        r = CliRunner().invoke(isur, ["check", "case", str(case.parent), "--json"])
        assert r.exit_code == 0, (case, r.output)
