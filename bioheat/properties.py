"""Thermal properties of tissues, with their sources.

Values come from ``../shared/REFERENCES.md`` ("Cryoablation"): the generic
cryo-model set (Micromachines 2025, 16:1321; as used since Rabin & Shitzer).
Figures that REFERENCES.md marks unconfirmed, and values chosen here without
a source, carry ``confirmed=False`` and a note; ``bioheat.json`` lists them.

All tissues share the phase-change interval (``PhaseChange``); each tissue has
its own conductivity, heat capacity, latent heat, perfusion and metabolic heat.
Heat capacities are volumetric (J/(m^3 K)) = density * specific heat.
"""

from __future__ import annotations

import dataclasses
import math

from bioheat.errors import BioheatInputError

DENSITY_KG_PER_M3 = 1000.0  # Micromachines 2025, 16:1321
BLOOD_SPECIFIC_HEAT_J_PER_KG_K = 3600.0  # Micromachines 2025
BLOOD_DENSITY_KG_PER_M3 = 1000.0  # as the tissue density, same source
BODY_TEMPERATURE_C = 37.0
PROBE_TEMPERATURE_C = -145.0  # argon probes level off at -140 to -150 C (Cryobiology 2025, PMID 40472720)
LETHAL_ISOTHERM_C = -20.0  # Hinshaw et al., JVIR 2010: -20 C matches complete necrosis best in vivo
GENERIC_PERFUSION_PER_S = 0.0005  # Micromachines 2025 (generic tissue)
KIDNEY_PERFUSION_PER_S = 0.06  # IT'IS database via REFERENCES.md (unconfirmed)


@dataclasses.dataclass(frozen=True)
class PhaseChange:
    """Latent heat is released uniformly between ``solidus_c`` and ``liquidus_c``.

    Micromachines 2025: phase change between -8 C and -1 C. ``solidus_c ==
    liquidus_c`` is allowed (isothermal change, used by the Neumann test).
    """

    solidus_c: float = -8.0
    liquidus_c: float = -1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.solidus_c) and math.isfinite(self.liquidus_c)) or self.liquidus_c < self.solidus_c:
            raise BioheatInputError(f"phase change: need solidus_c <= liquidus_c, got {self.solidus_c}, {self.liquidus_c}")


@dataclasses.dataclass(frozen=True)
class Tissue:
    """Pennes properties of one tissue (SI units)."""

    name: str
    k_unfrozen_w_per_m_k: float = 0.5  # Micromachines 2025
    k_frozen_w_per_m_k: float = 2.0  # Micromachines 2025
    c_unfrozen_j_per_m3_k: float = 3600.0 * DENSITY_KG_PER_M3  # Micromachines 2025
    c_frozen_j_per_m3_k: float = 1800.0 * DENSITY_KG_PER_M3  # Micromachines 2025
    latent_heat_j_per_m3: float = 250e6  # Micromachines 2025 (300 MJ/m3 in Rabin & Shitzer, unconfirmed)
    perfusion_per_s: float = GENERIC_PERFUSION_PER_S
    blood_c_j_per_m3_k: float = BLOOD_SPECIFIC_HEAT_J_PER_KG_K * BLOOD_DENSITY_KG_PER_M3
    metabolic_w_per_m3: float = 4200.0  # Micromachines 2025
    confirmed: bool = True
    note: str = "Micromachines 2025, 16:1321 (generic cryo tissue)"

    def __post_init__(self) -> None:
        positive = ("k_unfrozen_w_per_m_k", "k_frozen_w_per_m_k", "c_unfrozen_j_per_m3_k", "c_frozen_j_per_m3_k",
                    "latent_heat_j_per_m3", "blood_c_j_per_m3_k")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise BioheatInputError(f"tissue {self.name}: {name} must be positive, got {v}")
        for name in ("perfusion_per_s", "metabolic_w_per_m3"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise BioheatInputError(f"tissue {self.name}: {name} must be >= 0, got {v}")

    @property
    def perfusion_w_per_m3_k(self) -> float:
        """Pennes perfusion coefficient w_b rho_b c_b."""
        return self.perfusion_per_s * self.blood_c_j_per_m3_k

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _unconfirmed(name: str, perfusion: float, note: str) -> Tissue:
    return Tissue(name=name, perfusion_per_s=perfusion, confirmed=False, note=note)


#: Default tissue per anatomy category (``cryoplan`` categories). "soft_tissue"
#: fills every voxel that no structure claims (fat, muscle, as the thesis does).
DEFAULT_TISSUES: dict[str, Tissue] = {
    "soft_tissue": Tissue(name="soft_tissue"),
    "kidney": _unconfirmed("kidney", KIDNEY_PERFUSION_PER_S,
                           "perfusion 0.06 1/s from the IT'IS database via REFERENCES.md (unconfirmed); rest generic"),
    "tumor": _unconfirmed("tumor", KIDNEY_PERFUSION_PER_S,
                          "no source for renal tumour perfusion: kidney value used (higher perfusion freezes less, "
                          "so the check errs on the safe side); rest generic"),
    "liver": _unconfirmed("liver", GENERIC_PERFUSION_PER_S, "no liver-specific source in REFERENCES.md: generic values"),
    "spleen": _unconfirmed("spleen", GENERIC_PERFUSION_PER_S, "no spleen-specific source: generic values"),
    "colon": _unconfirmed("colon", GENERIC_PERFUSION_PER_S, "no colon-specific source: generic values"),
    "bowel": _unconfirmed("bowel", GENERIC_PERFUSION_PER_S, "no bowel-specific source: generic values"),
    "pancreas": _unconfirmed("pancreas", GENERIC_PERFUSION_PER_S, "no pancreas-specific source: generic values"),
    "bone": _unconfirmed("bone", GENERIC_PERFUSION_PER_S, "no bone-specific source: generic values"),
    "vessel": _unconfirmed("vessel", GENERIC_PERFUSION_PER_S,
                           "Pennes cannot model flow in large vessels (a heat sink): generic values, unconfirmed"),
    "muscle": Tissue(name="muscle"),
    "skin": Tissue(name="skin"),
    "body": Tissue(name="body"),
    "other": Tissue(name="other"),
}


def tissue_for(category: str) -> Tissue:
    """The default tissue of a cryoplan anatomy category (generic soft tissue if unknown)."""
    return DEFAULT_TISSUES.get(category, DEFAULT_TISSUES["soft_tissue"])
