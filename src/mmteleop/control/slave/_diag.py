"""Indices of the diagnostics vector the compiled step fills (names in DIAG_NAMES)."""

from __future__ import annotations

(
    D_P,
    D_SIGMA_MIN,
    D_DAMPING,
    D_RANK,
    D_SATURATED,
    D_VSCALE,
    D_ASCALE,
    D_CLAMPED,
    D_RESIDUAL,
    D_SWITCHED,
    N_DIAG,
) = range(11)

#: Keys of ``SlaveCommand.diagnostics``, in index order.
DIAG_NAMES = (
    "P",  # criterion (4.6) of the method [-]
    "sigma_min",  # smallest singular value of the task Jacobian used
    "damping",  # DLS damping lambda (0 in the thesis method)
    "rank",  # numerical rank of the task Jacobian (C.1 tolerance)
    "saturated",  # smooth: joints saturated at a limit bound and re-solved
    "velocity_scale",  # uniform factor of the velocity limits (1: none)
    "acceleration_scale",  # factor of the acceleration step (1: none)
    "clamped",  # entries cut by the final position guard
    "residual",  # |J M u - xi| of the final command (base columns included) [mixed]
    "switched",  # 1 if the base rule toggled in this period
)
