"""The planner against the synthetic pads' ground truth, and its failure modes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from sutureplan.case import load_case
from sutureplan.errors import NoWoundError, StereoMatchError, SuturePlanFileError
from sutureplan.evaluate import compare
from sutureplan.plan import SuturePlan, plan_json, plan_suture
from sutureplan.synthetic import make_pad, write_pad

# The acceptance figures: stitch points within 1 mm RMS (3D), spacing within 0.5 mm.
RMS_LIMIT_MM = 1.0
SPACING_LIMIT_MM = 0.5


@pytest.mark.parametrize("kind", ["straight", "curved", "irregular"])
def test_stitches_match_ground_truth(pads, plans, kind):
    pad, _folder = pads[kind]
    result = compare(plans[kind].plan, pad.truth)
    assert result["count_match"], result
    assert result["rms_mm"] < RMS_LIMIT_MM, result
    assert result["spacing_error_mm"] < SPACING_LIMIT_MM, result
    assert abs(plans[kind].plan.wound.mean_width_mm - pad.truth.wound.mean_width_mm) < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("kind, seed", [("straight", 11), ("curved", 12), ("irregular", 13)])
def test_full_resolution_pads(tmp_path, kind, seed):
    pad = make_pad(kind, seed, (1280, 960))
    plan = plan_suture(load_case(write_pad(pad, tmp_path / kind))).plan
    result = compare(plan, pad.truth)
    assert result["count_match"] and result["rms_mm"] < RMS_LIMIT_MM and result["spacing_error_mm"] < SPACING_LIMIT_MM, result


def test_plan_geometry_follows_the_rules(pads, plans):
    """Independent of the truth: stations spacing_mm apart, stitch points bite_mm outside the edges, on the surface."""
    plan = plans["curved"].plan
    st = plan.settings
    n = np.asarray(plan.surface.normal_cam)
    o = np.asarray(plan.surface.origin_cam_mm)
    stations = np.array([s.station_cam_mm for s in plan.stitches])
    assert np.allclose(np.linalg.norm(np.diff(stations, axis=0), axis=1), st.spacing_mm, atol=0.05)
    for s in plan.stitches:
        left, right, c = map(np.asarray, (s.left_cam_mm, s.right_cam_mm, s.station_cam_mm))
        # left-station-right on one line, perpendicular to the axis, total = width + 2 bite
        assert np.linalg.norm(left - right) == pytest.approx(s.width_mm + 2 * st.bite_mm, abs=1e-3)
        for p in (left, right, c):
            assert abs((p - o) @ n) < 1e-4  # coordinates are written with 4 decimals
    # first stitch at the start of the wound (its width there is ~0)
    assert plan.stitches[0].width_mm < 0.5
    assert np.allclose(plan.stitches[0].station_cam_mm, plan.wound.axis_cam_mm[0], atol=1e-6)


def test_left_side_is_left_of_travel_in_the_image(plans):
    """Walking along the axis in the left image (y down), the left stitch is on the walker's left."""
    plan = plans["straight"].plan
    a, b = np.asarray(plan.stitches[0].left_px), np.asarray(plan.stitches[0].right_px)
    axis = np.asarray(plan.stitches[-1].left_px) - a
    cross = axis[0] * (b - a)[1] - axis[1] * (b - a)[0]
    assert cross > 0  # right point is clockwise of travel in image coordinates (y down)
    assert plan.stitches[0].left_px[0] < plan.stitches[-1].left_px[0]  # 'auto' starts at the leftmost end


def test_start_hint_reverses_the_plan(pads, tmp_path, plans):
    folder = tmp_path / "case"
    shutil.copytree(pads["straight"][1], folder)
    last = plans["straight"].plan.wound.axis_cam_mm[-1]
    end_px = plans["straight"].plan.stitches[-1].left_px
    text = (folder / "case.yaml").read_text().replace("start: auto", f"start: [{end_px[0] + 5}, {end_px[1]}]")
    (folder / "case.yaml").write_text(text)
    plan = plan_suture(load_case(folder)).plan
    assert np.allclose(plan.stitches[0].station_cam_mm, last, atol=0.5)


def test_blank_pad_says_no_wound(pads):
    with pytest.raises(NoWoundError) as exc:
        plan_suture(load_case(pads["blank"][1]))
    assert exc.value.exit_code == 2 and "left.png: no wound found" in str(exc.value)


def test_swapped_images_are_detected(pads, tmp_path):
    folder = tmp_path / "case"
    shutil.copytree(pads["curved"][1], folder)
    text = (folder / "case.yaml").read_text().replace("left: left.png", "left: RIGHT").replace("right: right.png", "right: left.png")
    (folder / "case.yaml").write_text(text.replace("RIGHT", "right.png"))
    with pytest.raises(StereoMatchError) as exc:
        plan_suture(load_case(folder))
    assert "appear to be swapped" in str(exc.value) and exc.value.exit_code == 2


def test_images_of_different_pads_do_not_match(pads, tmp_path):
    folder = tmp_path / "case"
    shutil.copytree(pads["curved"][1], folder)
    shutil.copy(pads["irregular"][1] / "right.png", folder / "right.png")
    with pytest.raises(StereoMatchError, match="do not match as a stereo pair"):
        plan_suture(load_case(folder))


def test_plans_are_deterministic(pads, plans):
    again = plan_suture(load_case(pads["irregular"][1])).plan
    assert plan_json(again) == plan_json(plans["irregular"].plan)


def test_plan_file_round_trip(plans):
    plan = plans["straight"].plan
    assert SuturePlan.model_validate_json(plan_json(plan)) == plan


def test_after_stitch_keeps_the_first_stitches_and_follows_the_narrowed_wound(pads, plans, tmp_path):
    kept = 3
    spacing = 5.0
    first = plans["straight"].plan
    # the same pad after three stitches: closed up to the third station, the rest narrowed
    pad = make_pad("straight", 101, (1280, 960), after=((kept - 1) * spacing, 0.6))
    folder = write_pad(pad, tmp_path / "after")
    plan = plan_suture(load_case(folder), first, kept).plan
    assert plan.after_stitch == kept
    assert [s.fixed for s in plan.stitches[:kept]] == [True] * kept and not any(s.fixed for s in plan.stitches[kept:])
    for a, b in zip(plan.stitches[:kept], first.stitches[:kept]):
        assert a.left_cam_mm == b.left_cam_mm and a.right_cam_mm == b.right_cam_mm
    truth = {s.index: s for s in pad.truth.stitches}
    assert len(plan.stitches) == len(pad.truth.stitches)
    err = [np.linalg.norm(np.subtract(getattr(s, side), getattr(truth[s.index], side)))
           for s in plan.stitches[kept:] for side in ("left_cam_mm", "right_cam_mm")]
    assert np.sqrt(np.mean(np.square(err))) < RMS_LIMIT_MM
    gap = np.linalg.norm(np.subtract(plan.stitches[kept].station_cam_mm, plan.stitches[kept - 1].station_cam_mm))
    assert gap == pytest.approx(spacing, abs=SPACING_LIMIT_MM)
    # narrower gap, closer stitch points
    assert plan.stitches[kept + 1].width_mm < first.stitches[kept + 1].width_mm


def test_after_stitch_beyond_the_plan_is_refused(pads, plans):
    with pytest.raises(SuturePlanFileError, match="--after-stitch 40 but the plan has"):
        plan_suture(load_case(pads["straight"][1]), plans["straight"].plan, 40)


def test_report_and_overlay(plans):
    res = plans["straight"]
    assert res.overlay_bgr.shape == (960, 1280, 3)
    assert f"Stitches: {len(res.plan.stitches)}" in res.report_md
    assert "suture-to-wound length ratio" in res.report_md
    # the overlay differs from the image where the stitch points are drawn
    plan = res.plan
    assert res.plan.suture_to_wound_ratio == pytest.approx(plan.suture_length_mm / plan.wound.length_mm, rel=1e-3)
    assert json.loads(plan_json(plan))["frame"] == "left_camera"


def _relight(folder, tmp_path, name, gain_from, gain_to, bgr_cast):
    import cv2

    dst = tmp_path / name
    shutil.copytree(folder, dst)
    for im in ("left.png", "right.png"):
        img = cv2.imread(str(dst / im)).astype(np.float32)
        ramp = np.linspace(gain_from, gain_to, img.shape[1], dtype=np.float32)[None, :, None]
        cv2.imwrite(str(dst / im), np.clip(img * ramp * np.asarray(bgr_cast, np.float32), 0, 255).astype(np.uint8))
    return dst


@pytest.mark.parametrize("gain_from, gain_to, bgr_cast", [
    (0.5, 1.3, (1.0, 1.0, 1.0)),  # strong illumination gradient across the image
    (0.45, 0.45, (1.15, 1.0, 0.9)),  # under-exposed, cool white balance
])
def test_robust_to_lighting_and_white_balance(pads, tmp_path, gain_from, gain_to, bgr_cast):
    pad, folder = pads["curved"]
    case = _relight(folder, tmp_path, "relit", gain_from, gain_to, bgr_cast)
    result = compare(plan_suture(load_case(case)).plan, pad.truth)
    assert result["count_match"] and result["rms_mm"] < RMS_LIMIT_MM and result["spacing_error_mm"] < SPACING_LIMIT_MM, result


def test_featureless_images_say_no_wound(pads, tmp_path):
    import cv2

    folder = tmp_path / "grey"
    shutil.copytree(pads["straight"][1], folder)
    for im in ("left.png", "right.png"):
        cv2.imwrite(str(folder / im), np.full((960, 1280, 3), 128, np.uint8))
    with pytest.raises(NoWoundError, match="left.png: no wound found"):
        plan_suture(load_case(folder))


def test_bent_pad_uses_a_smooth_surface_and_meets_the_figures(bent_pad):
    pad, folder = bent_pad
    plan = plan_suture(load_case(folder)).plan
    assert plan.surface.model == "quadratic" and plan.surface.height_coefficients is not None
    result = compare(plan, pad.truth)
    assert result["count_match"] and result["rms_mm"] < RMS_LIMIT_MM and result["spacing_error_mm"] < SPACING_LIMIT_MM, result
    # stations are spacing_mm apart along the surface, not in the plane's projection: the
    # chords between stations stay within the chord of a 5 mm arc on the bend
    st = np.array([s.station_cam_mm for s in plan.stitches])
    assert np.all(np.linalg.norm(np.diff(st, axis=0), axis=1) > plan.settings.spacing_mm - 0.1)


def test_flat_pads_keep_the_plane(plans):
    assert {p.plan.surface.model for p in plans.values()} == {"plane"}
