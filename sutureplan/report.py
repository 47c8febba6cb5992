"""``report.md``: the plan in words and a table, for the surgeon."""

from __future__ import annotations


def render_report(plan) -> str:
    w = plan.wound
    st = plan.settings
    lines = [
        f"# Suture plan: {plan.case}",
        "",
        f"- Frame: left camera (OpenCV: x right, y down, z forward), mm. Generator: isur {plan.generator.version}.",
        f"- Settings: spacing {st.spacing_mm:g} mm, bite {st.bite_mm:g} mm, start {st.start}.",
        f"- Wound: length {w.length_mm:.1f} mm, mean width {w.mean_width_mm:.2f} mm, max width {w.max_width_mm:.2f} mm, "
        f"area {w.area_mm2:.1f} mm^2.",
        f"- Pad surface: plane, fit RMS {plan.surface.rms_mm:.2f} mm ({plan.surface.inlier_fraction:.0%} inliers); "
        f"distance {sum(x * x for x in plan.surface.origin_cam_mm) ** 0.5:.0f} mm from the left camera.",
        f"- Stitches: {len(plan.stitches)}"
        + (f" ({plan.after_stitch} kept from the previous plan)" if plan.after_stitch else "")
        + f"; suture length {plan.suture_length_mm:.1f} mm (path through the stitch points, no tissue depth or knots), "
        f"suture-to-wound length ratio {plan.suture_to_wound_ratio:.2f}.",
        "",
        "| # | width at station (mm) | left point (mm) | right point (mm) | left px | right px | kept |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in plan.stitches:
        f3 = lambda v: "(" + ", ".join(f"{x:.1f}" for x in v) + ")"  # noqa: E731
        lines.append(
            f"| {s.index} | {s.width_mm:.2f} | {f3(s.left_cam_mm)} | {f3(s.right_cam_mm)} | {f3(s.left_px)} | {f3(s.right_px)} | "
            f"{'yes' if s.fixed else ''} |"
        )
    lines.append("")
    return "\n".join(lines)
