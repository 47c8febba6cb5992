"""``isur plan``: the planners (cryoablation probes, running sutures)."""

import click

from cli.lazy import LazyGroup


@click.group(cls=LazyGroup, lazy_subcommands={"cryo": "cli.plan_cryo:cryo", "suture": "cli.plan_suture:suture"})
def plan() -> None:
    """Plan a procedure from a case folder."""
