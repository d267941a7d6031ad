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
    D_P_RULE,
    D_PA_TASK,
    N_DIAG,
) = range(13)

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
    "pa_rule",  # the P_a the base rule saw: P_a, or (smooth) its braking forecast if lower
    "pa_task",  # smooth: rate [1/s] of P_a the P_a task added while the base moves (0: idle)
)
