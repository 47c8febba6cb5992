"""Cryo-planner benchmark: thesis planner vs the baseline, case by case, in one process.

    .venv/bin/python benchmarks/bench_planner.py [CASE_DIR ...] [--json out.json]

Without arguments it runs every case under datasets/phantoms/ and datasets/kits19/ (when present).
For each case and planner it prints the planning time (search, then the independent verifier
separately), probe count, tumour coverage, healthy tissue frozen (mL), achieved minimum margin and
the verifier's violations; then medians and the thesis/baseline ratios. Metrics are the
verifier's (``plan.metrics``), not the planner's own.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def default_cases() -> list[Path]:
    out = []
    for sub in ("phantoms", "kits19"):
        out += sorted(p.parent for p in (ROOT / "datasets" / sub).glob("*/case.yaml"))
    return out


def run_case(case_dir: Path, planner: str, seed: int = 0, margin_mm: float | None = None) -> dict:
    from cryoplan.anatomy import load_anatomy
    from cryoplan.case import load_case
    from cryoplan.planner import plan_case

    case = load_case(case_dir)
    if margin_mm is not None:  # the same case asking for a margin (model_copy keeps the case folder)
        case = case.model_copy(update={"constraints": case.constraints.model_copy(update={"target_margin_mm": margin_mm})})
    anatomy = load_anatomy(case)
    t0 = time.perf_counter()
    out = plan_case(case, anatomy, planner=planner, seed=seed)
    total = time.perf_counter() - t0
    t = out.diagnostics.get("timings_s", {})
    verify_s = t.get("verify_s", 0.0)
    row = {"case": case.case_id, "planner": planner, "feasible": out.feasible, "total_s": total,
           "verify_s": verify_s, "plan_s": total - verify_s, "blocking": out.diagnostics.get("blocking")}
    plan = out.plan or out.rejected_plan
    if plan is not None and plan.metrics is not None:
        m = plan.metrics
        row.update(n=m.n_needles, coverage=m.tumor_coverage if margin_mm is None else m.margin_coverage, healthy_ml=m.healthy_frozen_ml.get("total", 0.0),
                   min_margin_mm=m.min_margin_mm, violations=m.constraint_violations)
    return row


def fmt(row: dict) -> str:
    if "n" not in row:
        return f"{row['case']:<24} {row['planner']:<8} {row['plan_s']:6.2f} {row['verify_s']:6.2f}  infeasible ({row['blocking']})"
    mm = "-" if row["min_margin_mm"] is None else f"{row['min_margin_mm']:.2f}"
    return (f"{row['case']:<24} {row['planner']:<8} {row['plan_s']:6.2f} {row['verify_s']:6.2f} {row['n']:3d} "
            f"{100 * row['coverage']:8.3f} {row['healthy_ml']:8.2f} {mm:>7} {','.join(row['violations']) or '-'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("cases", nargs="*", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--margin-mm", type=float, default=None,
                    help="Override every case's target_margin_mm (coverage column then is margin coverage).")
    args = ap.parse_args(argv)
    cases = args.cases or default_cases()
    if not cases:
        print("no cases found (run `isur datasets make-phantoms`)")
        return 1
    if args.margin_mm is not None:
        print(f"every case with target_margin_mm = {args.margin_mm:g} (cover% is margin coverage)")
    print(f"{'case':<24} {'planner':<8} {'plan_s':>6} {'verify':>6} {'n':>3} {'cover%':>8} {'healthy':>8} {'margin':>7} violations")
    rows = []
    for c in cases:
        for planner in ("thesis", "baseline"):
            row = run_case(c, planner, margin_mm=args.margin_mm)
            rows.append(row)
            print(fmt(row), flush=True)
    th = [r for r in rows if r["planner"] == "thesis"]
    bl = [r for r in rows if r["planner"] == "baseline"]
    med_t = statistics.median(r["plan_s"] for r in th)
    med_b = statistics.median(r["plan_s"] for r in bl)
    med_tv = statistics.median(r["total_s"] for r in th)
    print()
    print(f"median planning time (search, no verifier): thesis {med_t:.2f} s, baseline {med_b:.2f} s, "
          f"ratio thesis/baseline {med_t / med_b:.2f}")
    print(f"median time including the verifier: thesis {med_tv:.2f} s")
    both = [(t, b) for t, b in zip(th, bl) if "n" in t and "n" in b and t["feasible"] and b["feasible"]]
    if both:
        nt, nb = sum(t["n"] for t, _ in both), sum(b["n"] for _, b in both)
        ht, hb = sum(t["healthy_ml"] for t, _ in both), sum(b["healthy_ml"] for _, b in both)
        print(f"on {len(both)} cases both planned: probes thesis {nt} vs baseline {nb} (ratio {nt / nb:.2f}); "
              f"healthy frozen {ht:.1f} vs {hb:.1f} mL (ratio {ht / hb:.2f})")
    ok_t = sum(1 for r in th if r["feasible"])
    ok_b = sum(1 for r in bl if r["feasible"])
    print(f"verified plans: thesis {ok_t}/{len(th)}, baseline {ok_b}/{len(bl)}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
