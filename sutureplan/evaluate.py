"""Compare a suture plan with a synthetic pad's ground truth (used by tests and benchmarks)."""

from __future__ import annotations

import numpy as np


def compare(plan, truth) -> dict:
    """RMS and max 3D error of the stitch points, and the worst spacing error, in mm.

    Stitches are matched by index; ``count_match`` says whether the plan has
    as many stitches as the truth.
    """
    n = min(len(plan.stitches), len(truth.stitches))
    err = []
    for a, b in zip(plan.stitches[:n], truth.stitches[:n]):
        err.append(np.linalg.norm(np.subtract(a.left_cam_mm, b.left_cam_mm)))
        err.append(np.linalg.norm(np.subtract(a.right_cam_mm, b.right_cam_mm)))
    stations = np.array([s.station_cam_mm for s in plan.stitches])
    gaps = np.linalg.norm(np.diff(stations, axis=0), axis=1) if len(stations) > 1 else np.zeros(0)
    spacing = truth.spacing_mm
    return {
        "stitches": len(plan.stitches),
        "truth_stitches": len(truth.stitches),
        "count_match": len(plan.stitches) == len(truth.stitches),
        "rms_mm": float(np.sqrt(np.mean(np.square(err)))) if err else float("nan"),
        "max_mm": float(np.max(err)) if err else float("nan"),
        "spacing_error_mm": float(np.max(np.abs(gaps - spacing))) if len(gaps) else 0.0,
        "length_error_mm": float(plan.wound.length_mm - truth.wound.length_mm) if truth.wound else float("nan"),
    }
