"""Synthetic pads shared by the suture tests (rendered once per session)."""

from __future__ import annotations

import pytest

from sutureplan.synthetic import make_pad, write_pad

SIZE = (1280, 960)  # the resolution; the accuracy figures are for it
KIND_SEEDS = {"straight": 101, "curved": 102, "irregular": 103, "blank": 104}


@pytest.fixture(scope="session")
def pads(tmp_path_factory):
    """kind -> (Pad, case folder) at 1280x960."""
    root = tmp_path_factory.mktemp("suture_pads")
    return {kind: (pad := make_pad(kind, seed, SIZE), write_pad(pad, root / kind)) for kind, seed in KIND_SEEDS.items()}


@pytest.fixture(scope="session")
def plans(pads):
    """kind -> PlanResult for the three wound kinds."""
    from sutureplan.case import load_case
    from sutureplan.plan import plan_suture

    return {kind: plan_suture(load_case(folder)) for kind, (_pad, folder) in pads.items() if kind != "blank"}


@pytest.fixture(scope="session")
def bent_pad(tmp_path_factory):
    """An irregular wound on a pad bent around a 150 mm cylinder (non-planar), and its case folder."""
    pad = make_pad("irregular", 105, SIZE, bend_radius_mm=150.0)
    return pad, write_pad(pad, tmp_path_factory.mktemp("suture_bent") / "bent")
