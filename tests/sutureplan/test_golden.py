"""Golden plan: pins the whole suture stage against regressions.

Regenerate (after an intended change) with ``python -m sutureplan.golden``.
"""

from __future__ import annotations

import difflib

from sutureplan import golden


def test_golden_plan_is_unchanged():
    expected = golden.GOLDEN.read_text()
    actual = golden.canonical(golden.golden_plan())
    if actual != expected:
        diff = "".join(difflib.unified_diff(expected.splitlines(True), actual.splitlines(True), "golden", "now", n=1))
        raise AssertionError(f"suture plan changed; if intended run `python -m sutureplan.golden`\n{diff[:4000]}")


def test_golden_is_canonical():
    text = golden.GOLDEN.read_text()
    assert '"version": ""' in text and '"git": null' in text
