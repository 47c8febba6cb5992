"""``isur execute``: run a cryo plan (or a thesis experiment) on the simulated robot."""

from __future__ import annotations

from pathlib import Path

import click

from cli.common import CommandError, atomic_output_dir, echo_json, force_option, json_option, progress

SCENARIOS = ("nominal", "force-spike", "tumor-miss", "needle-bend", "sensor-dropout")


@click.command("execute")
@click.argument("plan_path", metavar="PLAN", required=False, type=click.Path(path_type=Path))
@click.option("--case", "case_path", type=click.Path(path_type=Path), help="Case folder (or its case.yaml) the plan was made for.")
@click.option("--out", "out", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="Output folder (run.mcap, execution.json, figures).")
@click.option("--scenario", type=click.Choice(SCENARIOS), default="nominal", show_default=True, help="Fault to inject.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sensor noise (same seed, same run).")
@click.option("--reproduce", type=click.Choice(["thesis-admittance", "thesis-impedance", "thesis-switch", "thesis-fixtures"]),
              help="Run a thesis experiment (ch. 4.3.3, 4.4.3) instead of a plan.")
@click.option("--teleop", type=click.Choice(["two-layer", "pd", "rest-length", "assisted"]), is_flag=False,
              flag_value="assisted", default=None,
              help="Suture plans: hand both arms to the simulated surgeons (assisted mode, the default value). "
                   "Needle plans: coupling used after the switch to teleoperation.")
@click.option("--fixture-rotation", type=click.Choice(["on", "off"]), default="on", show_default=True,
              help="With --teleop on a suture plan: rotate the assistive force (Prop. 4, Algorithm 1).")
@force_option
@json_option
def execute(plan_path: Path | None, case_path: Path | None, out: Path, scenario: str, seed: int, reproduce: str | None,
            teleop: str | None, fixture_rotation: str, force: bool, as_json: bool) -> None:
    """Execute every needle of PLAN on the simulated I-SUR robot: supervised (statechart),
    collision-free approach (OMPL RRT-Connect + FCL), insertion under tank-based variable
    admittance control into layered tissue, logged to MCAP.

    With --reproduce, run the thesis's admittance or impedance experiment instead
    (thesis-switch, thesis-fixtures: the teleoperation experiments). A suture plan
    (suture_plan.json) runs the dual-arm suturing task instead; --teleop after PLAN.
    Exits 4 when the run does not end in a safe state.
    """
    if reproduce in ("thesis-switch", "thesis-fixtures") or (
            reproduce is None and plan_path is not None and _is_suture_plan(plan_path)):
        return _teleop_target(plan_path, out, reproduce, teleop, fixture_rotation == "on", seed, force, as_json)
    if teleop is not None:
        raise CommandError("--teleop on a needle plan needs the needle runner's teleoperation hook "
                           "(execute.teleop.switch_params_from_state), not wired yet; use it with a suture plan")
    if reproduce is None and (plan_path is None or case_path is None):
        raise CommandError("give PLAN and --case CASE, or --reproduce thesis-admittance|thesis-impedance")
    if reproduce is not None and plan_path is not None:
        raise CommandError("give either PLAN or --reproduce, not both")
    if out.exists() and out.is_dir() and any(out.iterdir()) and not force:
        raise CommandError(f"{out}: output directory is not empty (use --force to replace it)")
    from execute import runner

    with atomic_output_dir(out, force) as tmp:
        with progress(f"executing {reproduce or plan_path}", total=None):
            if reproduce is not None:
                res = runner.reproduce(reproduce, tmp, seed=seed, scenario=scenario)
            else:
                res = runner.execute_plan(plan_path, case_path, tmp, scenario=scenario, seed=seed)
    summary = {
        "out": str(out),
        "final_state": res.final_state,
        "safe": res.safe,
        "reason": res.reason,
        "sim_time_s": res.sim_time_s,
        "tank_min_j": res.tank.min_j,
        "energy_residual_j": res.energy_balance.residual_j,
        "tracking_error_max_mm": res.tracking_error_max_mm,
        "needles": [n.model_dump() for n in res.needles],
    }
    if as_json:
        echo_json(summary)
    else:
        click.echo(f"{out}: final state {res.final_state}" + (f" ({res.reason})" if res.reason else "")
                   + f", sim {res.sim_time_s:.1f} s, tank min {res.tank.min_j:.4f} J")
    if not res.safe:
        raise CommandError(f"{out}: run ended in unsafe state {res.final_state}", exit_code=4)


def _is_suture_plan(plan_path: Path) -> bool:
    from execute.suture_task import is_suture_plan_file

    return is_suture_plan_file(plan_path)


def _teleop_target(plan_path: Path | None, out: Path, reproduce: str | None, teleop: str | None, rotation: bool,
                   seed: int, force: bool, as_json: bool) -> None:
    """thesis-switch / thesis-fixtures, or a suture plan (autonomous or teleoperated)."""
    if reproduce is not None and plan_path is not None:
        raise CommandError("give either PLAN or --reproduce, not both")
    if reproduce is None and teleop not in (None, "assisted"):
        raise CommandError(f"--teleop {teleop} is for needle plans; a suture plan takes --teleop (assisted)")
    with atomic_output_dir(out, force) as tmp:
        with progress(f"executing {reproduce or plan_path}", total=None):
            if reproduce is not None:
                from execute.teleop import reproduce_target

                res = reproduce_target(reproduce, tmp, seed=seed)
            else:
                from execute.suture_task import execute_suture_plan_file

                res = execute_suture_plan_file(plan_path, tmp, teleop=teleop is not None, fixture_rotation=rotation,
                                               seed=seed)
    res = {"out": str(out), **res}
    if as_json:
        echo_json(res)
    elif reproduce is not None:
        click.echo(f"{out}: {reproduce} " + ", ".join(f"{k} {'pass' if v else 'FAIL'}" for k, v in res["checks"].items()))
    else:
        click.echo(f"{out}: final state {res['final_state']}, {res['bites']} bites, sim {res['total_time_s']:.1f} s, "
                   f"max bite error {res['max_bite_error_m'] * 1e3:.2f} mm")
    if reproduce is not None and not res["ok"]:
        raise CommandError(f"{out}: {reproduce}: a check failed", exit_code=4)
    if reproduce is None and not res["safe"]:
        raise CommandError(f"{out}: run ended in unsafe state {res['final_state']}", exit_code=4)
