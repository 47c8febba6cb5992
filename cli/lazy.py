"""A click group whose subcommands are imported only when they run.

Keeps `isur --help` fast and keeps heavy stages (MuJoCo, OMPL, JAX) out of
commands that do not need them.
"""

from __future__ import annotations

import importlib
import importlib.util

import click


class LazyGroup(click.Group):
    """Group with subcommands given as ``{"name": "module:attr"}``."""

    def __init__(self, *args, lazy_subcommands: dict[str, str] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy_subcommands = dict(lazy_subcommands or {})

    def list_commands(self, ctx):
        names = set(super().list_commands(ctx))
        for name, target in self.lazy_subcommands.items():
            if importlib.util.find_spec(target.split(":")[0]) is not None:
                names.add(name)
        return sorted(names)

    def get_command(self, ctx, cmd_name):
        if cmd_name in self.lazy_subcommands:
            module_name, attr = self.lazy_subcommands[cmd_name].split(":")
            if importlib.util.find_spec(module_name) is None:
                return None  # command registered but not shipped in this build
            module = importlib.import_module(module_name)
            command = getattr(module, attr)
            if not isinstance(command, click.Command):
                raise TypeError(f"{module_name}:{attr} is not a click command")
            return command
        return super().get_command(ctx, cmd_name)
