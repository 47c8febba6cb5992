"""Per-task figures the batch report links to (drawn on the workers, returned as PNG bytes)."""

from __future__ import annotations

import io

import numpy as np

MM_PER_M = 1e3
MAX_POINTS_PER_STRUCTURE = 4000
"""Surface points drawn per structure (an even stride through the vertices): enough for a shape."""
ICEBALL_POINTS = 600
COLORS = {"target": "#d62728", "organ": "#c8a165", "forbidden": "#444444", "skin": "#9ecae1"}
VIEWS = (("axial", 0, 1, "R (mm)", "A (mm)"), ("coronal", 0, 2, "R (mm)", "S (mm)"), ("sagittal", 1, 2, "A (mm)", "S (mm)"))


def _stride(v: np.ndarray, n: int) -> np.ndarray:
    return v[np.linspace(0, len(v) - 1, min(n, len(v))).astype(int)]


def _ellipsoid_points(center, axis, a, c, n: int = ICEBALL_POINTS) -> np.ndarray:
    """Points on an ellipsoid of revolution (semi-axes a, a, c with c along ``axis``), golden spiral."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    unit = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    return np.asarray(center) + unit[:, :1] * a * u + unit[:, 1:2] * a * w + unit[:, 2:] * c * axis


def plan_figure_png(anatomy, plan, title: str = "") -> bytes:
    """Three orthogonal projections (RAS mm) of the anatomy, the needles and their iceballs."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.2))
    FigureCanvasAgg(fig)
    clouds = []
    for s in anatomy.structures:
        if s.role == "skin":
            continue
        clouds.append((s.role, s.name, _stride(np.asarray(s.mesh.vertices) * MM_PER_M, MAX_POINTS_PER_STRUCTURE)))
    balls = [_ellipsoid_points(n.iceball.center_ras_mm, n.iceball.axis, n.iceball.semi_axes_mm[0], n.iceball.semi_axes_mm[2])
             for n in plan.needles]
    for i, (name, a, b, xl, yl) in enumerate(VIEWS):
        ax = fig.add_subplot(1, 3, i + 1)
        for role, sname, pts in clouds:
            ax.plot(pts[:, a], pts[:, b], ".", ms=1, alpha=0.35 if role != "target" else 0.7, color=COLORS.get(role, "k"),
                    label=sname if i == 0 else None)
        for pts in balls:
            ax.plot(pts[:, a], pts[:, b], ".", ms=1, alpha=0.25, color="#1f77b4")
        for n in plan.needles:
            e, t = np.asarray(n.entry_ras_mm), np.asarray(n.tip_ras_mm)
            ax.plot([e[a], t[a]], [e[b], t[b]], "-", lw=1.2, color="#2ca02c")
            ax.plot([t[a]], [t[b]], "o", ms=3, color="#2ca02c")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
    if clouds:
        fig.axes[0].legend(fontsize=6, markerscale=6, loc="best")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    return buf.getvalue()
