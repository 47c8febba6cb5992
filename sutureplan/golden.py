"""Golden suture plan: a regression pin for the whole suture stage.

``python -m sutureplan.golden`` renders the golden pad (640x480, fixed seed),
plans it, and rewrites tests/sutureplan/golden/plan_straight_640.json in
canonical form (sorted keys, 6 significant digits, version stamps blanked).
tests/sutureplan/test_golden.py fails with a diff when the plan changes.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

GOLDEN = Path(__file__).resolve().parents[1] / "tests" / "sutureplan" / "golden" / "plan_straight_640.json"
GOLDEN_KIND = "straight"
GOLDEN_SEED = 5
GOLDEN_SIZE = (640, 480)
SIGNIFICANT = 6


def _canon(obj):
    if isinstance(obj, float):
        return float(f"{obj:.{SIGNIFICANT}g}")
    if isinstance(obj, dict):
        return {k: _canon(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_canon(v) for v in obj]
    return obj


def canonical(plan) -> str:
    data = plan.model_dump(mode="json")
    data["generator"] = {"name": data["generator"]["name"], "version": "", "git": None}
    data["case"] = ""
    return json.dumps(_canon(data), indent=1, sort_keys=True) + "\n"


def golden_plan():
    from sutureplan.case import load_case
    from sutureplan.plan import plan_suture
    from sutureplan.synthetic import make_pad, write_pad

    pad = make_pad(GOLDEN_KIND, GOLDEN_SEED, GOLDEN_SIZE)
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_pad(pad, Path(tmp) / "golden")
        return plan_suture(load_case(folder)).plan


def main() -> int:
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    GOLDEN.write_text(canonical(golden_plan()))
    print(f"wrote {GOLDEN.relative_to(GOLDEN.parents[3])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
