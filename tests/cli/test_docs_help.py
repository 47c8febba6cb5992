"""Every command has a docs page whose --help block matches the live CLI."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import click
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "docs"))
update_help = importlib.import_module("update_help")


def all_commands() -> list[str]:
    from cli.main import isur

    out: list[str] = []

    def walk(cmd: click.Command, prefix: list[str]) -> None:
        ctx = click.Context(cmd)
        if isinstance(cmd, click.Group):
            for name in cmd.list_commands(ctx):
                walk(cmd.get_command(ctx, name), [*prefix, name])
        else:
            out.append(" ".join(prefix))

    walk(isur, ["isur"])
    return out


def documented() -> dict[str, Path]:
    found = {}
    for page in sorted((ROOT / "docs").glob("*.md")):
        for cmd in update_help.blocks(page.read_text()):
            found[cmd] = page
    return found


def test_every_command_has_a_docs_page():
    missing = [c for c in all_commands() if c not in documented()]
    assert not missing, f"commands without a docs help block: {missing}"


@pytest.mark.parametrize("page", sorted((ROOT / "docs").glob("*.md")), ids=lambda p: p.name)
def test_help_blocks_are_current(page):
    text = page.read_text()
    assert update_help.render(text) == text, f"{page.name} is stale: run python docs/update_help.py"
