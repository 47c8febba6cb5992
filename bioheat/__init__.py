"""bioheat stage: Pennes bioheat with freezing on a voxel grid (JAX), and the cryo plan check.

Public API (importing this package does not import JAX; the solve does)::

    from bioheat import check_plan, Protocol
    result = check_plan(case, anatomy, plan)          # cryoplan types
    result.metrics["tumor_fraction_lethal"], result.temperature_min_c
"""

from bioheat.check import BioheatResult, Region, check_geometry, check_plan
from bioheat.errors import BioheatError, BioheatInputError, SolverFailed
from bioheat.grid import Grid
from bioheat.probes import Phase, ProbeGeometry, Protocol
from bioheat.properties import DEFAULT_TISSUES, PhaseChange, Tissue

__all__ = [
    "BioheatError", "BioheatInputError", "BioheatResult", "DEFAULT_TISSUES", "Grid", "Phase", "PhaseChange",
    "ProbeGeometry", "Protocol", "Region", "SolverFailed", "Tissue", "check_geometry", "check_plan",
]
