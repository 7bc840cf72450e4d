"""Where the report evaluates the dynamics (Zomaya & Morris 1988, §5, Tables 2-4 and Figs 1-3): the
one definition the analysis, the sweep, the demo and the screenshots all use.

- the arms: the Stanford arm and the PUMA 560 (``config/*.yaml``);
- the operating points: every q_i = 0.4 (rad, or m for the Stanford arm's prismatic joint 3) and
  q̇_i = q̈_i = v, for the speeds v = 0.5 … 3.0;
- the loads: 0, 1 and 2 kg held by the hand, one table each (Tables 2, 3, 4).
"""
from __future__ import annotations

import numpy as np

Q_OP = 0.4
OPERATING_V = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
LOADS_BY_TABLE = {2: 0.0, 3: 1.0, 4: 2.0}
LOADS = tuple(LOADS_BY_TABLE.values())
ARMS = ("stanford", "puma560")
ARM_TITLES = {"stanford": "Stanford", "puma560": "PUMA 560"}


def operating_state(model, v: float):
    """(q, q̇, q̈) of the report's operating point with speed v: q_i = 0.4, q̇_i = q̈_i = v."""
    n = model.n
    return np.full(n, Q_OP), np.full(n, float(v)), np.full(n, float(v))
