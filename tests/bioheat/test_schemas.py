"""The published JSON Schemas of bioheat's files are current (regenerate: python -m bioheat.report)."""

from __future__ import annotations

import pytest

from bioheat import report


@pytest.mark.parametrize("name", sorted(report.schemas()))
def test_published_schema_is_current(name):
    published = (report.SCHEMAS / name).read_text()
    assert published == report.render(report.schemas()[name]), f"{name} is stale: run python -m bioheat.report"


def test_report_rejects_unknown_keys():
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        report.PhaseInfo(name="freeze", duration_s=60.0, typo=1)
