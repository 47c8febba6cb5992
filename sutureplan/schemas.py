"""JSON Schemas of the suture stage's file formats, published under docs/schemas/.

Regenerate with ``python -m sutureplan.schemas``; tests/sutureplan/test_schemas.py
fails when a published schema differs from the models.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

DOCS_SCHEMAS = Path(__file__).resolve().parents[1] / "docs" / "schemas"


def schemas() -> dict[str, dict]:
    from sutureplan.case import StereoCalibration, SutureCase
    from sutureplan.plan import SuturePlan
    from sutureplan.synthetic import SutureTruth

    return {
        "suture_case.schema.json": SutureCase.model_json_schema(),
        "suture_calibration.schema.json": StereoCalibration.model_json_schema(),
        "suture_plan.schema.json": SuturePlan.model_json_schema(),
        "suture_truth.schema.json": SutureTruth.model_json_schema(),
    }


def render(schema: dict) -> str:
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


def main() -> int:
    DOCS_SCHEMAS.mkdir(parents=True, exist_ok=True)
    for name, schema in schemas().items():
        (DOCS_SCHEMAS / name).write_text(render(schema))
        print(f"wrote docs/schemas/{name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
