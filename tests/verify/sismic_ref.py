"""Run a chart in sismic's Interpreter the way the Promela model's scripts drive it."""

from __future__ import annotations

import ast
import builtins

from execute.verify import FINAL, Model


class Anything:
    """Stands for the components a chart's actions call (planner.stop(), ...)."""

    def __getattr__(self, name):
        return self

    def __call__(self, *args, **kwargs):
        return self


def free_names(chart) -> set[str]:
    names: set[str] = set()
    codes = [chart.preamble] + [t.action for t in chart.transitions]
    for s in chart.states:
        st = chart.state_for(s)
        codes += [getattr(st, "on_entry", None), getattr(st, "on_exit", None)]
    for code in filter(None, codes):
        names |= {n.id for n in ast.walk(ast.parse(code)) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    return names - set(dir(builtins)) - {"send", "notify", "active", "event", "setdefault", "after", "idle"}


def run(chart, model: Model, script) -> list[tuple]:
    """(event consumed, deepest state, chart flags) after the init step and every macro step."""
    from sismic.interpreter import Interpreter
    from sismic.model import FinalState

    ctx = {n: Anything() for n in free_names(chart) - set(model.chart_flags)}
    ctx.update({i: False for i in model.inputs})
    interp = Interpreter(chart, initial_context=ctx)
    out: list[tuple] = []

    def deepest(step) -> str:
        conf = interp.configuration
        if conf:
            return conf[-1]
        finals = [s for s in step.entered_states if isinstance(chart.state_for(s), FinalState)]
        return finals[-1] if finals else FINAL

    def drain() -> None:
        while True:
            step = interp.execute_once()
            if step is None:
                return
            out.append((step.event.name if step.event else None, deepest(step),
                        {f: bool(interp.context[f]) for f in model.chart_flags}))

    drain()
    for event, inputs in script:
        if interp.final:
            break
        for name, value in inputs.items():
            interp.context[name] = value
        if event is not None:
            interp.queue(event)
        drain()
    return out


def model_run(steps: list[dict]) -> list[tuple]:
    return [(s.get("event"), s["state"], s["flags"]) for s in steps if s["step"] in ("init", "macro")]
