"""Write the JSON Schema of every cryo file format into docs/schemas/.

Run ``python docs/update_schemas.py``; tests/cryoplan/test_schemas.py fails when a
published schema differs from the models.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SCHEMAS = Path(__file__).resolve().parent / "schemas"


def schemas() -> dict[str, dict]:
    from cryoplan.case import case_json_schema
    from cryoplan.plan import plan_json_schema

    return {"cryo_case.schema.json": case_json_schema(), "cryo_plan.schema.json": plan_json_schema()}


def render(schema: dict) -> str:
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


def main() -> int:
    SCHEMAS.mkdir(exist_ok=True)
    for name, schema in schemas().items():
        (SCHEMAS / name).write_text(render(schema))
        print(f"wrote docs/schemas/{name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
