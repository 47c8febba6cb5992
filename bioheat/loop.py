"""The plan check loop (``isur plan cryo --verify``): plan, simulate the freeze, adjust, re-check.

The planner places ellipsoid iceballs; the union of single-probe ellipsoids is not the
combined iceball, and the ellipsoid model itself may be optimistic for the tissue at hand.
After each plan this loop runs the bioheat check and, while the simulated lethal isotherm
leaves part of the tumour uncovered:

1. lengthens every freeze phase once, up to ``MAX_FREEZE_S`` (15 min: the longest freeze in
   common double-freeze protocols), and re-checks the same needles;
2. otherwise shrinks the iceball the planner plans with, by the cube root of the simulated
   lethal fraction (the volume the model overstates), and plans again, which adds or moves
   probes; the written plan keeps the case's iceball model, so ``isur check plan`` still
   applies to it unchanged.

It stops when the tumour is covered, after ``max_rounds`` simulations, or when the planner
finds no admissible plan with the smaller iceball. Every round is recorded.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Callable

from bioheat.check import DEFAULT_SPACING_M, BioheatResult, check_plan
from bioheat.probes import Phase, Protocol

log = logging.getLogger(__name__)

MAX_FREEZE_S = 900.0
"""Longest single freeze the loop will prescribe (15 min)."""

COVERED_FRACTION = 0.999
"""Simulated lethal fraction that counts as covered: 0.1 % of tumour voxels is below one voxel layer
of a 20 mm tumour at 0.5 mm, the check's own discretisation."""

MIN_ICEBALL_SCALE = 0.4
"""The planning iceball is never shrunk below 40 % of the model (beyond that the model is wrong, not
the plan, and the loop says so)."""


@dataclasses.dataclass
class LoopResult:
    outcome: object  # cryoplan.planner.PlanOutcome of the last plan
    check: BioheatResult | None
    protocol: Protocol
    rounds: list[dict]
    covered: bool
    iceball_scale: float

    def report_md(self) -> str:
        lines = ["", "## Bioheat verification (`--verify`)", "",
                 "| round | needles | freeze phases (min) | planning iceball scale | tumour below lethal isotherm | margin (mm) | change |",
                 "|---|---|---|---|---|---|---|"]
        for r in self.rounds:
            margin = "-" if r["margin_mm"] is None else f"{r['margin_mm']:.1f}"
            lines.append(f"| {r['round']} | {r['n_needles']} | {', '.join(f'{m:g}' for m in r['freeze_min'])} | "
                         f"{r['iceball_scale']:.3f} | {100 * r['tumor_fraction_lethal']:.2f} % | {margin} | {r['change']} |")
        verdict = ("the simulated lethal isotherm covers the tumour" if self.covered else
                   "the simulated lethal isotherm does NOT cover the tumour; see the last round")
        lines += ["", f"Result: {verdict}.", ""]
        return "\n".join(lines)


def _lengthen(protocol: Protocol) -> Protocol | None:
    if all(p.duration_s >= MAX_FREEZE_S for p in protocol.phases if p.probes_on):
        return None
    phases = tuple(Phase(p.name, max(p.duration_s, MAX_FREEZE_S)) if p.probes_on else p for p in protocol.phases)
    return dataclasses.replace(protocol, phases=phases)


def _scaled_case(case, scale: float):
    ib = case.cryoprobe.iceball
    small = ib.model_copy(update={"diameter_mm": ib.diameter_mm * scale, "length_mm": ib.length_mm * scale})
    return case.model_copy(update={"cryoprobe": case.cryoprobe.model_copy(update={"iceball": small})})


def _with_case_model(case, anatomy, plan, scale: float, rounds: list[dict]):
    """The plan's needles with the case's own iceball model, re-verified, with the loop in provenance."""
    from cryoplan.plan import needle_from_entry_tip
    from cryoplan.verify import verify_plan

    needles = [needle_from_entry_tip(n.index, n.entry_ras_m, n.tip_ras_m, case.cryoprobe.iceball, n.grid_hole)
               for n in plan.needles]
    plan = plan.model_copy(update={"needles": needles})
    report = verify_plan(case, anatomy, plan)
    params = dict(plan.provenance.parameters) if plan.provenance else {}
    params["bioheat_loop"] = {"planning_iceball_scale": scale, "rounds": len(rounds)}
    prov = plan.provenance.model_copy(update={"parameters": params}) if plan.provenance else None
    return plan.model_copy(update={"metrics": report.as_metrics(), "provenance": prov}), report


def plan_and_check(case, anatomy, *, planner: str = "thesis", params: dict | None = None, seed: int = 0,
                   spacing_m: float = DEFAULT_SPACING_M, protocol: Protocol = Protocol(), max_rounds: int = 4,
                   progress: Callable[[str], None] | None = None, plan_fn=None) -> LoopResult:
    """Plan ``case``, check it with the bioheat simulation and adjust until the lethal isotherm covers it."""
    from cryoplan.planner import plan_case

    plan_fn = plan_fn or plan_case
    say = progress or (lambda msg: None)
    scale = 1.0
    outcome = plan_fn(case, anatomy, planner=planner, params=params, seed=seed)
    rounds: list[dict] = []
    check = None
    change = "initial plan"
    for r in range(max_rounds):
        if not outcome.feasible:
            break
        say(f"bioheat check, round {r + 1}")
        check = check_plan(case, anatomy, outcome.plan, spacing_m=spacing_m, protocol=protocol)
        frac = float(check.metrics["tumor_fraction_lethal"])
        rounds.append({"round": r + 1, "n_needles": len(outcome.plan.needles),
                       "freeze_min": [p.duration_s / 60 for p in protocol.phases if p.probes_on],
                       "iceball_scale": scale, "tumor_fraction_lethal": frac,
                       "margin_mm": check.metrics.get("margin_mm"), "change": change})
        log.info("bioheat round %d: %.2f %% of the tumour below the lethal isotherm", r + 1, 100 * frac)
        if frac >= COVERED_FRACTION or r == max_rounds - 1:
            break
        longer = _lengthen(protocol)
        if longer is not None:
            protocol = longer
            change = f"freezes lengthened to {MAX_FREEZE_S / 60:g} min"
            continue
        new_scale = max(MIN_ICEBALL_SCALE, scale * max(frac, 0.05) ** (1 / 3))
        if new_scale >= scale - 1e-6:
            break
        replanned = plan_fn(_scaled_case(case, new_scale), anatomy, planner=planner, params=params, seed=seed)
        if not replanned.feasible:
            # keep the last checked plan: it is admissible, only not confirmed by the simulation
            rounds[-1]["change"] += (f"; replanning with the iceball scaled to {new_scale:.3f} found no admissible plan "
                                     f"({replanned.diagnostics.get('blocking')})")
            break
        scale, outcome = new_scale, replanned
        change = f"replanned with the planning iceball scaled to {scale:.3f}"
    covered = bool(rounds) and rounds[-1]["tumor_fraction_lethal"] >= COVERED_FRACTION
    if outcome.feasible and scale != 1.0:
        plan, report = _with_case_model(case, anatomy, outcome.plan, scale, rounds)
        outcome = dataclasses.replace(outcome, plan=plan, verify=report)
    if outcome.feasible and not rounds:
        covered = False
    return LoopResult(outcome, check, protocol, rounds, covered, scale)
