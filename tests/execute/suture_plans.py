"""Hand-built suture plans with known geometry, in sutureplan's format (test helper).

A straight wound along the left camera's x axis, 300 mm in front of it on a plane facing the
camera; stations every 5 mm from the start, stitch points 5 mm either side (thesis 4.4.1).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

# sutureplan's golden plan, used as the template for the fields the task does not read
# (generator, settings, diagnostics), so these plans follow the format as it evolves.
TEMPLATE = Path(__file__).resolve().parents[1] / "sutureplan" / "golden" / "plan_straight_640.json"


def straight_wound_plan(n_stitches: int = 2, depth_mm: float = 300.0, spacing_mm: float = 5.0,
                        offset_mm: float = 5.0) -> dict[str, Any]:
    length = spacing_mm * (n_stitches - 1) + 4.0
    x0 = -length / 2
    axis = [[x0 + i, 0.0, depth_mm] for i in range(int(length) + 1)]
    stitches = []
    for i in range(n_stitches):
        x = x0 + 2.0 + spacing_mm * i
        stitches.append({"index": i, "station_cam_mm": [x, 0.0, depth_mm],
                         "left_cam_mm": [x, -offset_mm, depth_mm], "right_cam_mm": [x, offset_mm, depth_mm],
                         "left_px": [0.0, 0.0], "right_px": [0.0, 0.0], "width_mm": 2.0})
    plan = {
        "schema_version": 1,
        "generator": {"name": "tests", "version": "0", "git": None},
        "frame": "left_camera", "units": "mm", "case": "straight", "settings": {},
        "surface": {"model": "plane", "origin_cam_mm": [0.0, 0.0, depth_mm], "normal_cam": [0.0, 0.0, -1.0],
                    "rms_mm": 0.0, "inlier_fraction": 1.0},
        "wound": {"axis_cam_mm": axis, "left_edge_cam_mm": [[p[0], -1.0, p[2]] for p in axis],
                  "right_edge_cam_mm": [[p[0], 1.0, p[2]] for p in axis], "width_mm": [2.0] * len(axis),
                  "length_mm": length, "mean_width_mm": 2.0, "max_width_mm": 2.0, "area_mm2": 2.0 * length},
        "stitches": stitches,
        "suture_length_mm": 2 * offset_mm * n_stitches, "suture_to_wound_ratio": 2 * offset_mm * n_stitches / length,
        "diagnostics": {"coarse_matched_fraction": 1.0, "fine_matched_fraction": 1.0, "disparity_range_px": [0, 1],
                        "redness_pad": 0.0, "redness_wound": 1.0, "redness_threshold": 0.5, "separation": 1.0},
    }
    if TEMPLATE.exists():
        base = copy.deepcopy(json.loads(TEMPLATE.read_text()))
        for key in ("case", "suture_length_mm", "suture_to_wound_ratio"):
            base[key] = plan[key]
        for key in ("surface", "wound"):  # keep any newer fields of the template
            base[key] = {**base[key], **plan[key]}
        base["stitches"] = [{**base["stitches"][0], **st} for st in plan["stitches"]]
        base.pop("after_stitch", None)
        return base
    return plan
