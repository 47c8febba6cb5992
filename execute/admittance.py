"""Variable admittance control with an energy tank (thesis sec. 2.3.1, eqs. 2.19-2.33).

The interaction model is written in the error coordinates ``e = x_ref - x_d``::

    Lambda_c e'' + D_d e' + K_c e = F_ext + w,            w = -K_v(t) e   (2.26, 2.27)
    T' = sigma e'^T D_d e' - w^T e'                        (tank, energy form of 2.26)

and the position-controlled robot follows ``x_ref = x_d + e`` (the thesis assumes
``x = x_ref``). Matrices are diagonal (the thesis's choice in ch. 4.3.3), passed
as vectors. The inertia is constant (``Lambda_v = 0``): shaping it needs an
acceleration measurement (Remark 2), which this robot does not have.

Notes on the thesis's equations:

- (2.26) writes the tank's stored power as ``p^T Lambda_c^-1 K_d(t) Lambda_c^-1 p``
  with the stiffness in the dissipation slot of (2.24); the dissipation of the
  model is the damping, ``e'^T D_d e'`` (as in 2.43 for impedance), used here.
- Discrete time: one step is the trapezoidal (implicit midpoint) rule with the
  force and ``K_v`` held over the step. For this linear model it makes the
  discrete energy balance exact: ``dH_c = h v_m.(F + w) - h v_m.D v_m`` with
  ``v_m`` the mid-step velocity, so Prop. 1 holds to round-off
  (``constants.PASSIVITY_RTOL_EXACT``), not only to O(h).
- A step whose payment would take the tank to epsilon or below is recomputed
  with ``w = 0``: the tank never drops below epsilon (2.27, "priority to passivity").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from execute.tank import TankParams, TankState, tank_can_pay, tank_step

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AdmittanceParams:
    """Diagonal admittance parameters; thesis ch. 4.3.3 (translational part) by default."""

    inertia_kg: tuple[float, ...] = (0.5, 0.5, 0.5)
    damping_n_s_per_m: tuple[float, ...] = (50.0, 50.0, 50.0)
    stiffness_c_n_per_m: tuple[float, ...] = (10.0, 10.0, 10.0)


@dataclass(frozen=True)
class AdmittanceState:
    """Error-coordinate state ``e = x_ref - x_d`` and its rate (n,) float."""

    e_m: np.ndarray
    v_m_per_s: np.ndarray

    @classmethod
    def zero(cls, n: int = 3) -> "AdmittanceState":
        return cls(np.zeros(n), np.zeros(n))


@dataclass(frozen=True)
class StepInfo:
    w_n: np.ndarray  # the variable input actually implemented
    applied: bool  # False when the tank could not pay (constant behaviour)
    dissipated_j: float
    paid_j: float  # energy given by the tank (w . v_m h)
    supplied_j: float  # F_ext . v_m h, the energy supplied at the port


def _solve(p: AdmittanceParams, s: AdmittanceState, f: np.ndarray, k_total: np.ndarray, h: float):
    lam = np.asarray(p.inertia_kg)
    d = np.asarray(p.damping_n_s_per_m)
    v_mid = (2.0 * lam * s.v_m_per_s + h * (f - k_total * s.e_m)) / (2.0 * lam + h * d + 0.5 * h * h * k_total)
    e_mid = s.e_m + 0.5 * h * v_mid
    return v_mid, e_mid


def admittance_step(
    state: AdmittanceState,
    tank: TankState,
    params: AdmittanceParams,
    tank_params: TankParams,
    f_ext_n: np.ndarray,
    stiffness_v_n_per_m: np.ndarray,
    dt_s: float,
) -> tuple[AdmittanceState, TankState, StepInfo]:
    """One control period of (2.26)-(2.27). Returns the new model and tank states.

    ``f_ext_n`` (n,) external force held over the step; ``stiffness_v_n_per_m`` (n,)
    the variable stiffness ``K_v(t)`` (>= 0) requested for this step.
    """
    f = np.asarray(f_ext_n, dtype=float)
    kv = np.asarray(stiffness_v_n_per_m, dtype=float)
    kc = np.asarray(params.stiffness_c_n_per_m)
    d = np.asarray(params.damping_n_s_per_m)
    h = dt_s
    v_mid, e_mid = _solve(params, state, f, kc + kv, h)
    w = -kv * e_mid
    paid = h * float(w @ v_mid)
    applied = True
    if not tank_can_pay(tank, tank_params, paid):
        v_mid, e_mid = _solve(params, state, f, kc, h)
        w = np.zeros_like(f)
        paid = 0.0
        applied = False
    dissipated = h * float(v_mid @ (d * v_mid))
    new = AdmittanceState(e_m=state.e_m + h * v_mid, v_m_per_s=2.0 * v_mid - state.v_m_per_s)
    new_tank = tank_step(tank, tank_params, dissipated, paid) if tank_params.enabled else tank
    info = StepInfo(w_n=w, applied=applied, dissipated_j=dissipated, paid_j=paid, supplied_j=h * float(f @ v_mid))
    return new, new_tank, info


def storage_j(
    state: AdmittanceState, tank: TankState, params: AdmittanceParams, tank_params: TankParams, stiffness_v: np.ndarray
) -> float:
    """Storage function of the controlled system.

    With a tank: W = H_c + T (2.29). Without one: the natural energy of the
    variable model, V = 1/2 e'^T Lambda e' + 1/2 e^T K_d(t) e (2.20).
    """
    lam = np.asarray(params.inertia_kg)
    kc = np.asarray(params.stiffness_c_n_per_m)
    kin = 0.5 * float(state.v_m_per_s @ (lam * state.v_m_per_s))
    if tank_params.enabled:
        return kin + 0.5 * float(state.e_m @ (kc * state.e_m)) + tank.energy_j
    kd = kc + np.asarray(stiffness_v)
    return kin + 0.5 * float(state.e_m @ (kd * state.e_m))
