"""Stage run functions of the batch (run on the workers; see ``tasks.registry``).

Each takes a ``TaskInput`` and returns a ``StageOutput``. They only translate:
load the case, call the stage library, flatten what it reports into metrics and
keep its files as artifacts. Stage libraries are imported inside the functions,
so a worker imports only the stages it runs.
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np

from cli.batching.tasks import StageOutput, TaskInput

log = logging.getLogger(__name__)

M3_PER_ML = 1e-6
MM_PER_M = 1e3
MAX_DISTANCE_SAMPLES = 500
"""Target vertices used for target-to-structure distances in ``validate`` (an even stride; the
distance is then an upper bound within the mesh's vertex spacing, plenty for a dataset overview)."""


def _load(inp: TaskInput):
    from cryoplan.anatomy import load_anatomy
    from cryoplan.case import load_case

    case = load_case(inp.case_dir)
    return case, load_anatomy(case, repair=bool(inp.params.get("repair", False)))


def _samples(mesh, n: int = MAX_DISTANCE_SAMPLES) -> np.ndarray:
    v = np.asarray(mesh.vertices)
    return v[np.linspace(0, len(v) - 1, min(n, len(v))).astype(int)]


def run_validate(inp: TaskInput) -> StageOutput:
    """Load the case and its anatomy (all of cryoplan's checks) and report its geometry.

    Metrics: structure counts, volumes (mL), the tumour's equivalent-sphere diameter and
    extent, its depth below the skin (centroid to skin surface) and the smallest distance
    from the tumour surface to each forbidden structure and to any of them (mm).
    """
    import trimesh

    case, anatomy = _load(inp)
    target = anatomy.target.mesh
    vol_ml = anatomy.target.volume_m3 / M3_PER_ML
    metrics: dict = {
        "n_structures": len(anatomy.structures),
        "n_organs": len(anatomy.organs),
        "n_forbidden": len(anatomy.forbidden),
        "target_volume_ml": vol_ml,
        "target_diameter_mm": 2 * (3 * anatomy.target.volume_m3 / (4 * np.pi)) ** (1 / 3) * MM_PER_M,
        "target_extent_mm": float(np.max(target.extents)) * MM_PER_M,
        "grid_holes": case.insertion_grid.n_u * case.insertion_grid.n_v,
        "all_watertight": all(s.mesh.is_watertight for s in anatomy.structures),
        "volume_ml": {s.name: s.volume_m3 / M3_PER_ML for s in anatomy.structures},
    }
    _, depth, _ = trimesh.proximity.closest_point(anatomy.skin.mesh, np.asarray([target.centroid]))
    metrics["target_depth_mm"] = float(depth[0]) * MM_PER_M
    pts = _samples(target)
    dists = {}
    for s in anatomy.forbidden:
        _, d, _ = trimesh.proximity.closest_point(s.mesh, pts)
        dists[s.name] = float(d.min()) * MM_PER_M
    metrics["target_to_forbidden_mm"] = dists
    metrics["min_target_to_forbidden_mm"] = min(dists.values()) if dists else None
    return StageOutput(metrics=metrics)


def run_plan(inp: TaskInput) -> StageOutput:
    """Plan probes with ``cryoplan.planner.plan_case``; the plan is checked by the independent
    verifier (``cryoplan.verify.verify_plan``; the planner runs it on every plan it returns, and
    it is run here when an outcome comes without its report).

    Status ``infeasible`` when the planner finds no admissible plan (its blocking constraint is
    the ``blocking`` metric), ``check-failed`` when the verifier rejects the plan. Metrics: the
    verifier's (coverage, margins, healthy tissue frozen, clearances, angles), ``n_violations``,
    the planner's timings. Artifacts: ``plan.json``, ``report.md``, ``diagnostics.json`` and the
    overview figure ``overview.png`` (``cryoplan.figures.render_overview``).
    """
    from cryoplan.plan import plan_to_json
    from cryoplan.planner import plan_case
    from cryoplan.verify import verify_plan

    case, anatomy = _load(inp)
    params = {k: v for k, v in inp.params.items() if k != "repair"}
    t0 = time.perf_counter()
    outcome = plan_case(case, anatomy, planner=inp.planner or "thesis", params=params or None, seed=inp.seed)
    metrics: dict = {"plan_runtime_s": time.perf_counter() - t0, "feasible": bool(outcome.feasible)}
    diagnostics = _jsonable(outcome.diagnostics or {})
    metrics["timings_s"] = diagnostics.get("timings_s", {})
    metrics["fcl_queries"] = diagnostics.get("fcl_queries")
    artifacts = {"diagnostics.json": json.dumps(diagnostics, indent=2, sort_keys=True, default=str).encode()}
    if outcome.report_md:
        artifacts["report.md"] = outcome.report_md.encode()
    plan = outcome.plan if outcome.plan is not None else getattr(outcome, "rejected_plan", None)
    if plan is None:
        blocking = diagnostics.get("blocking")
        metrics["blocking"] = None if blocking is None else str(blocking)
        return StageOutput("infeasible", metrics, artifacts, note=str(diagnostics.get("message", "infeasible")))
    report = getattr(outcome, "verify", None) or verify_plan(case, anatomy, plan)
    metrics.update(report.metrics)
    metrics["n_violations"] = len(report.violations)
    metrics["violations"] = "; ".join(report.violations)
    artifacts["plan.json"] = plan_to_json(plan).encode()
    figure = _overview_png(case, anatomy, plan, f"{inp.case_id} ({plan.planner})")
    if figure is not None:
        artifacts["overview.png"] = figure
    status = "ok" if report.ok else "check-failed"
    return StageOutput(status, metrics, artifacts, figure="overview.png" if figure is not None else None,
                       note="; ".join(report.violations))


def _overview_png(case, anatomy, plan, title: str) -> bytes | None:
    """The planner's overview figure as PNG bytes; a figure never fails a task."""
    import tempfile
    from pathlib import Path

    from cryoplan.figures import render_overview

    with tempfile.TemporaryDirectory(prefix="isur-batch-fig-") as tmp:
        path = Path(tmp) / "overview.png"
        try:
            render_overview(path, case, anatomy, plan, title=title)
            return path.read_bytes()
        except Exception as exc:  # noqa: BLE001
            log.warning("%s: overview figure failed: %s", case.case_id, exc)
            return None


def _upstream_plan(inp: TaskInput):
    from cryoplan.plan import CryoPlan

    return CryoPlan.model_validate_json(inp.upstream("plan.json"))


def run_bioheat(inp: TaskInput) -> StageOutput:
    """Check the upstream plan with ``bioheat.check.check_plan``."""
    from bioheat.check import check_plan

    case, anatomy = _load(inp)
    plan = _upstream_plan(inp)
    result = check_plan(case, plan, **dict(inp.params))
    return _generic_output(result)


def run_execute(inp: TaskInput) -> StageOutput:
    """Execute the upstream plan on the simulated robot (``execute.run``)."""
    from execute import run as execute_run

    case, anatomy = _load(inp)
    plan = _upstream_plan(inp)
    result = execute_run(case, plan, seed=inp.seed, **dict(inp.params))
    return _generic_output(result)


def _generic_output(result) -> StageOutput:
    metrics = dict(getattr(result, "metrics", {}) or {})
    violations = list(getattr(result, "violations", []) or [])
    metrics["n_violations"] = len(violations)
    metrics["violations"] = "; ".join(map(str, violations))
    ok = getattr(result, "ok", not violations)
    return StageOutput("ok" if ok else "check-failed", metrics, note="; ".join(map(str, violations)))


def _jsonable(obj):
    return json.loads(json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
