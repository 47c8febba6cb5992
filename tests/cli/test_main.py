"""The isur entry point as a user calls it."""

from __future__ import annotations

import subprocess
import sys

from click.testing import CliRunner

from cli.main import COMMANDS, isur
from cryoplan.version import isur_version


def _run(*args):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], capture_output=True, text=True, timeout=120)


def test_version():
    r = _run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"isur, version {isur_version()}"


def test_help_lists_shipped_commands():
    r = CliRunner().invoke(isur, ["--help"])
    assert r.exit_code == 0
    assert "plan" in r.output and "check" in r.output and "datasets" in r.output


def test_unknown_command_is_bad_input():
    r = _run("plna")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "No such command" in r.stderr


def test_missing_argument_is_bad_input():
    r = _run("check", "plan")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_every_registered_module_exists():
    import importlib.util

    missing = [name for name, target in COMMANDS.items() if importlib.util.find_spec(target.split(":")[0]) is None]
    assert not missing, f"registered commands without a module: {missing}"
