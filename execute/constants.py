"""Tolerances and fixed numerical parameters of the execution stage, each with its reason."""

# Control period of the high-level loop (thesis ch. 4.3.2: 1 kHz).
CONTROL_DT_S = 1e-3

# Relative tolerance of the discrete passivity balance (Prop. 1) for the
# admittance model: the trapezoidal update makes the balance exact up to
# floating-point round-off, which accumulates as ~1e-16 per step per joule;
# 1e-9 relative leaves six orders of margin over 1e5 steps.
PASSIVITY_RTOL_EXACT = 1e-9
# Absolute floor of the same balance in joules (round-off near zero energy).
PASSIVITY_ATOL_J = 1e-12

# Numerical floor used when a time-varying stiffness derivative is compared to
# zero to classify a change as "instant" versus "gradual" (N/m per step).
STIFFNESS_STEP_TOL_N_PER_M = 1e-9
