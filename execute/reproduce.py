"""The two thesis experiments (ch. 4.3.3), with the parameters of REFERENCES.md.

- ``thesis-admittance``: autonomous insertion by the I-SUR robot under the
  tank-based variable admittance: Lambda_d 0.5 kg, D_d 50 N s/m, K_c 10 N/m,
  tank upper 10 J, epsilon 0.1 J; the supervisor's sequence of Fig. 4.15 with a
  stiffness profile per state (Fig. 4.17) into a layered phantom.
- ``thesis-impedance``: the WAM setup (Fig. 4.24): P_start, P0, P1, linear moves
  with fixed orientation, 10 s pause at P0, D_d 1 N s/m, K_c 1800 N/m and K_v
  per Table 4.1 with its time windows, Lambda_d = Lambda(x).
"""

from __future__ import annotations

import logging

import numpy as np

from execute import tissue as tis
from execute.registration import NeedleTask
from execute.supervisor import StiffnessCommand

log = logging.getLogger(__name__)

# Fig. 4.17's values are not given numerically in the thesis; these follow its
# description (compliant in free motion, stiff to puncture; instant and gradual
# changes) and are this project's choice.
ADMITTANCE_STIFFNESS = {
    "home": StiffnessCommand(0.0, 0.0),
    "move_to_needle_change": StiffnessCommand(300.0, 4.0),  # gradual
    "wait_mount": StiffnessCommand(300.0, 0.0),
    "approach": StiffnessCommand(1500.0, 0.0),  # instant, with the needle's weight on the sensor
    "contact": StiffnessCommand(600.0, 3.0),  # gradual relaxation before touching the skin
    "penetrate": StiffnessCommand(6000.0, 0.0),  # instant: stiff for the puncture, skin already loaded
    "stopped": StiffnessCommand(300.0, 3.0),  # gradual relaxation, needle held by the tissue
    "exception": StiffnessCommand(6000.0, 0.0),
}

PHANTOM_LAYERS = (tis.SKIN, tis.FAT, tis.KIDNEY, tis.TUMOR)


def admittance_phantom_site(entry_m=(0.0, 0.0, 0.05), direction=(0.0, 0.0, -1.0), depth_to_tumor_center_m=0.055):
    from execute.loop import NeedleSite

    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u)
    e = np.asarray(entry_m, float)
    stack = tis.TissueStack(PHANTOM_LAYERS)
    tops = stack.tops_m
    tumor = (float(tops[3]), float(tops[3] + PHANTOM_LAYERS[3].thickness_m))
    task = NeedleTask(0, e, e + depth_to_tumor_center_m * u, u)
    return NeedleSite(task=task, entry_true_m=e, stack=stack, tumor_depth_range_m=tumor)


def run_thesis_admittance(mlog=None, seed: int = 0, scenario=None):
    from execute.constants import CONTROL_DT_S
    from execute.loop import AdmittanceLoop, Scenario
    from execute.scene import isur_scene
    from execute.sim import Physics
    from execute.tank import TankParams

    physics = Physics.from_xml(isur_scene(CONTROL_DT_S), CONTROL_DT_S)
    loop = AdmittanceLoop(
        physics=physics,
        needles=[admittance_phantom_site()],
        stiffness=ADMITTANCE_STIFFNESS,
        tank_params=TankParams(upper_j=10.0, epsilon_j=0.1, initial_j=1.0),
        scenario=scenario or Scenario(),
        seed=seed,
        mlog=mlog,
        contact_offset_m=-0.003,
    )
    loop.run(max_s=200.0)
    return loop
