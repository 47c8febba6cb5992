"""Rewrite the ``--help`` blocks in docs/*.md from the live CLI.

A block is marked in a page as::

    <!-- help: isur plan cryo -->
    ```text
    ...
    ```
    <!-- /help -->

Run ``python docs/update_help.py`` after changing a command's options;
``tests/cli/test_docs_help.py`` fails when a block is stale.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from click.testing import CliRunner

DOCS = Path(__file__).resolve().parent
BLOCK = re.compile(r"(<!-- help: (?P<cmd>[^>]+?) -->\n)```text\n.*?```\n(<!-- /help -->)", re.S)


def help_text(command_line: str) -> str:
    from cli.main import isur

    words = command_line.split()
    assert words[0] == "isur", command_line
    result = CliRunner().invoke(isur, [*words[1:], "--help"], prog_name="isur", terminal_width=100)
    if result.exit_code != 0:
        raise RuntimeError(f"{command_line} --help failed: {result.output}")
    return result.output


def render(page: str) -> str:
    def repl(m: re.Match) -> str:
        return f"{m.group(1)}```text\n{help_text(m.group('cmd'))}```\n{m.group(3)}"

    return BLOCK.sub(repl, page)


def blocks(page: str) -> list[str]:
    return [m.group("cmd") for m in BLOCK.finditer(page)]


def main() -> int:
    for path in sorted(DOCS.glob("*.md")):
        text = path.read_text()
        new = render(text)
        if new != text:
            path.write_text(new)
            print(f"updated {path.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
