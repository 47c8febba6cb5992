"""Published JSON Schemas of the suture formats are current and strict."""

from __future__ import annotations

import json

import jsonschema
import pytest

from sutureplan import schemas


@pytest.mark.parametrize("name", sorted(schemas.schemas()))
def test_published_schema_is_current(name):
    published = (schemas.DOCS_SCHEMAS / name).read_text()
    assert published == schemas.render(schemas.schemas()[name]), f"docs/schemas/{name} is stale: run python -m sutureplan.schemas"


def test_plan_and_calibration_validate_against_published_schemas(pads, plans):
    from sutureplan.plan import plan_json

    plan_schema = json.loads((schemas.DOCS_SCHEMAS / "suture_plan.schema.json").read_text())
    jsonschema.validate(json.loads(plan_json(plans["straight"].plan)), plan_schema)
    calib_schema = json.loads((schemas.DOCS_SCHEMAS / "suture_calibration.schema.json").read_text())
    calib = json.loads((pads["straight"][1] / "calib.json").read_text())
    jsonschema.validate(calib, calib_schema)
    calib["extra"] = 1
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(calib, calib_schema)
