"""The paper's published numbers, as *reference data* for comparison only.

Nothing in the implementation reads these: the controllers are derived from the
models (base_station/dual_rate.py) and the table is computed by the runner.
"""

from __future__ import annotations

# Table 1 (section 5.2). J1, J2 in the paper's (unstated) length unit, J3 in s, J4 in %.
TABLE1: dict[str, dict[str, float]] = {
    "a": {"J1": 1671.8, "J2": 44.55, "J3": 22.4, "J4": 50.0},
    "b": {"J1": 1043.4, "J2": 38.76, "J3": 22.0, "J4": 100.0},
    "c": {"J1": 1029.9, "J2": 44.33, "J3": 22.0, "J4": 50.0},
    "d": {"J1": 1030.0, "J2": 44.33, "J3": 22.0, "J4": 48.18},
    "e": {"J1": 1184.4, "J2": 44.97, "J3": 22.0, "J4": 26.13},
}

# Eqs. (46)-(49) as printed: numerator and denominator in descending powers of z.
COEFFS: dict[str, dict[str, list[float]]] = {
    "Gr_NT": {"num": [6.0, 4.0], "den": [1.0, -1.0]},  # (46)
    "Gr_T": {"num": [6.0, -1.0], "den": [1.0, -1.0]},  # (47)
    "G1": {"num": [1.0, -0.4734, 0.05731], "den": [1.0, -1.191, 0.1914]},  # (48)
    "G2": {"num": [6.576, -5.78, 1.27], "den": [1.0, -0.9578, 0.2394]},  # (49)
}

# Printed precision: the paper rounds to 4 significant digits.
COEFF_RTOL = 5e-3
