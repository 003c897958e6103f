"""Anatomical joint-angle limits of the hand model (deg), shared by the IK's prior and checks.py.

Approximate static ranges from the hand-tracking literature (e.g. Lin, Wu & Huang 2000; Cobos et al.
2008). ``checks.check_angle_limits`` flags a dof outside them; the IK uses the flexion limits to choose
between the two PIP positions that fit the sensors equally (ik.py, ``IKOptions.pip_choice``).
Kept in a module of its own so the IK does not import checks.py (which pulls in the calibration code).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from bighand_capture.hand.names import FINGER_DOF, FINGERS, N_DOF, dof_index

_FINGER_LIMITS_DEG: dict[str, tuple[float, float]] = {
    "mcp_twist": (-25.0, 25.0),
    "mcp_flexion": (-45.0, 100.0),
    "mcp_abduction": (-35.0, 35.0),
    "pip_flexion": (-10.0, 125.0),
    "dip_flexion": (-30.0, 100.0),
}
_THUMB_LIMITS_DEG: dict[str, tuple[float, float]] = {
    "mcp_twist": (-60.0, 60.0),
    "mcp_flexion": (-50.0, 90.0),
    "mcp_abduction": (-60.0, 70.0),
    "pip_flexion": (-30.0, 100.0),
    "dip_flexion": (-35.0, 100.0),
}

#: {finger: {dof: (min_deg, max_deg)}} used by ``check_angle_limits`` and the IK's prior by default.
ANATOMICAL_LIMITS_DEG: dict[str, dict[str, tuple[float, float]]] = {
    f: dict(_THUMB_LIMITS_DEG if f == "thumb" else _FINGER_LIMITS_DEG) for f in FINGERS
}

LimitTable = Mapping[str, Mapping[str, tuple[float, float]]]


def limits_arrays(limits: LimitTable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (31,) arrays for the dof vector; global dof are unbounded (-inf, inf)."""
    table = ANATOMICAL_LIMITS_DEG if limits is None else limits
    lo = np.full(N_DOF, -np.inf)
    hi = np.full(N_DOF, np.inf)
    for f, finger in enumerate(FINGERS):
        for k, name in enumerate(FINGER_DOF):
            if finger in table and name in table[finger]:
                lo[dof_index(f, k)], hi[dof_index(f, k)] = table[finger][name]
    return lo, hi


def flexion_limits(limits: LimitTable | None = None) -> np.ndarray:
    """(5, 6) per finger: MCP, PIP and DIP flexion (lo, hi) deg, as the IK's prior uses them."""
    lo, hi = limits_arrays(limits)
    out = np.empty((5, 6))
    for f in range(5):
        for j, k in enumerate((1, 3, 4)):  # FINGER_DOF: mcp_flexion, pip_flexion, dip_flexion
            out[f, 2 * j], out[f, 2 * j + 1] = lo[dof_index(f, k)], hi[dof_index(f, k)]
    return out
