"""isur plan cryo --verify: the plan check loop on the thesis phantom (coarse grid for speed)."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from cli.main import isur

ROOT = Path(__file__).resolve().parents[2]
CASE = ROOT / "datasets" / "phantoms" / "kidney_box_t1"


def _exit_code(r) -> int:
    """The code the console script exits with (stage errors carry it as ``exit_code``)."""
    if r.exception is None or isinstance(r.exception, SystemExit):
        return r.exit_code
    return getattr(r.exception, "exit_code", 1)


def test_verify_loop_records_rounds_and_writes_a_checkable_plan(tmp_path):
    out = tmp_path / "plan"
    r = CliRunner().invoke(isur, ["plan", "cryo", str(CASE), "--out", str(out), "--verify", "--verify-spacing-mm", "2",
                                  "--verify-rounds", "3", "--no-figure", "--json"])
    code = _exit_code(r)
    assert code in (0, 4), r.output
    summary = json.loads(r.output)
    rounds = summary["bioheat"]["rounds"]
    assert 1 <= len(rounds) <= 3
    assert summary["bioheat"]["covered"] == (rounds[-1]["tumor_fraction_lethal"] >= 0.999)
    assert (code == 0) == summary["bioheat"]["covered"]
    if len(rounds) >= 2:
        # the first adjustment lengthens the freezes of the same needles: a longer freeze cannot freeze less
        assert rounds[1]["change"].startswith("freezes lengthened")
        assert rounds[1]["n_needles"] == rounds[0]["n_needles"]
        assert rounds[1]["tumor_fraction_lethal"] >= rounds[0]["tumor_fraction_lethal"] - 1e-9
        assert min(rounds[1]["freeze_min"]) > min(rounds[0]["freeze_min"])
    report = (out / "report.md").read_text()
    assert "## Bioheat verification" in report and report.count("\n| ") >= len(rounds)
    bio = json.loads((out / "bioheat" / "bioheat.json").read_text())
    assert abs(bio["metrics"]["tumor_fraction_lethal"] - rounds[-1]["tumor_fraction_lethal"]) < 1e-9
    # the written plan keeps the case's iceball model, so the independent verifier accepts it as is
    c = CliRunner().invoke(isur, ["check", "plan", str(out / "plan.json"), "--case", str(CASE), "--json"])
    assert c.exit_code == 0, c.output


def test_bad_protocol_is_bad_input(tmp_path):
    r = CliRunner().invoke(isur, ["plan", "cryo", str(CASE), "--out", str(tmp_path / "o"), "--verify",
                                  "--protocol", "freeze10m"])
    assert _exit_code(r) == 2
    assert not (tmp_path / "o").exists()
