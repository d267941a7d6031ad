"""Options of the slave controller (thesis sections 4.1 and 6.3.2).

The thesis leaves kappa1, kappa2, c_alpha, epsilon and delta open (docs/thesis.md, reading 9)
and tuned delta_l / delta_h for another model (item 10). Every default below says why;
docs/slave.md derives the thresholds and compares the two methods with numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from mmteleop.configtools import require

#: Best arm manipulability P_a (4.8) over the LWA3 workspace (random search over the
#: joint box, 20 000 samples: 0.02556; the optimum is about 0.026). docs/slave.md.
PA_BEST = 0.026
#: Thesis ratio delta_l / delta_h = 0.036 / 0.042 (section 6.3.2), kept for our arm.
THESIS_THRESHOLD_RATIO = 0.036 / 0.042
#: delta_h as a fraction of PA_BEST: the home pose (P_a = 0.0199 = 0.77 PA_BEST) must sit
#: in the fixed-base region with a margin, a stretched arm must fall below delta_l.
DELTA_H_FRACTION = 0.70

_DELTA_H = DELTA_H_FRACTION * PA_BEST  # 0.0182
_DELTA_L = THESIS_THRESHOLD_RATIO * _DELTA_H  # 0.0156

# Indices of the packed parameter vector handed to the compiled step.
(
    P_DELTA_L,
    P_DELTA_H,
    P_C_ALPHA,
    P_KAPPA1,
    P_KAPPA2,
    P_KAPPA_LIMIT,
    P_EPSILON,
    P_DELTA,
    P_RANK_EPS,
    P_SIGMA0,
    P_LAMBDA_MAX,
    P_WEIGHT_FLOOR,
    P_PA_REF,
    P_SING_PA,
    P_SING_ANGLE,
    P_SING_SPEED,
    P_LIMIT_ACC,
    P_WEIGHT_RATE,
    P_THESIS_STRICT,
    P_ANTICIPATION,
    P_PA_GAIN,
    P_PA_TARGET,
    P_PA_SPEED,
    N_PARAMS,
) = range(24)


@dataclass(frozen=True)
class SlaveConfig:
    """Options of :class:`~mmteleop.control.slave.SlaveController`.

    Attributes:
        method: ``"smooth"`` (default): smooth joint-limit activation, saturation of a
            joint at a limit with the end-effector task re-solved by the others,
            damped least squares; ``"thesis"``: the literal hierarchy (4.12) with the
            switching limit task (4.1)-(4.3) and the singularity rule of 6.3.2.
        ee_frame: Frame of the commanded twist and of the end-effector task: ``"ee"``
            (robot.toml ``[ee]``: the flange with world-like axes at home,
            conventions.md), ``"flange"`` (the DH frame of 3.43) or ``"arm_6"`` (the
            thesis' frame, 6.2.2).
        delta_l: The base is released when P_a (4.8) drops below this (6.3.2). Thesis
            0.036 cannot be reached by the real LWA3 (best P_a is 0.026): re-derived as
            ``(0.036 / 0.042) * delta_h``.
        delta_h: The base is fixed again when P_a rises above this: 0.70 of the best
            attainable P_a, so that the home pose (P_a = 0.0199) is fixed-base with a
            9 % margin while a stretched arm (elbow at -1.0 rad, P_a = 0.0098) is not.
        c_alpha: alpha of (4.9) while the base moves; 0.5 weighs the whole-body and
            the arm criteria equally (the thesis only requires c_alpha > 0).
        kappa1: Gain of the manipulability gradient w1 (4.10) [rad/s per unit of P per
            rad]. |dP_a/dq| is about 0.02 /rad over the workspace, so 20 gives posture
            rates of about 0.4 rad/s: fast enough to restore P_a within a few seconds
            while the base moves (thesis Fig. 7.5), slow against the 2 rad/s limit.
        kappa2: Gain of the posture term w2 (4.11) [1/s]: 0.5 returns the roll joints
            qa3 and qa5 to zero with a 2 s time constant.
        kappa_limit: Smooth method only: rate [rad/s] of the null-space push out of the
            limit zone at full activation (0 outside it). 0.5 rad/s is a quarter of the
            joint speed limit.
        epsilon: Width [rad] of the joint-limit zone: epsilon of (4.2) in the thesis
            method, the width of the smooth activation in the smooth one. 0.15 rad is
            far more than one period at full speed (2 rad/s x 10 ms = 0.02 rad), so the
            thesis' switch can catch a joint before its limit at 100 Hz and faster.
        delta: Velocity task (4.3) of an active thesis limit [rad/s]; negative as the
            thesis requires. -0.5 rad/s leaves the zone within 0.3 s.
        rank_eps: Relative rank tolerance of the SVD pseudoinverse: singular values
            below ``rank_eps * max(rows, cols) * sigma_max`` count as zero (appendix
            C.1, which uses the float32 epsilon of Eigen's MatrixXf; kept).
        damping_sigma0: Smooth method: damped least squares starts when the smallest
            singular value of the task Jacobian falls below this; 0.05 is a quarter of
            its value at home (0.195) and is reached with the elbow at about -0.35 rad.
        damping_max: Smooth method: damping lambda at sigma_min = 0 (Nakamura's
            ``lambda^2 = lambda_max^2 (1 - (sigma_min / sigma0)^2)``); equal to sigma0
            so the damped gain ``sigma / (sigma^2 + lambda^2)`` stays bounded by 10.
        weight_floor: Smooth method: smallest column weight of a joint at its limit, so
            a joint in the zone still takes part (and can leave) rather than freeze.
        pa_reference: Smooth method: scale of the whole-body term, which is the ratio
            sigma_min / sigma_1 of Jbar (0 worst, 1 best) times this; PA_BEST keeps it
            commensurate with P_a so kappa1 means the same in both terms.
        thesis_singular_pa: Thesis method: below this P_a the singularity rule of 6.3.2
            is armed. 0.2 delta_l (the elbow at about -0.45 rad).
        thesis_singular_angle: Thesis method: joints 2, 4 and 6 closer to zero than
            this [rad] while the rule is armed are driven away from zero.
        thesis_singular_speed: The "arbitrary negative value" of 6.3.2 [rad/s] given to
            such a joint (negative is the bent side of the home pose).
        limit_acceleration: Respect the acceleration limits of robot.toml over one
            period (uniform interpolation from the previous command), stops included:
            a zero twist brakes at the limits (``limits.hold_brake``). False: zero at
            once, as 6.3.2 prints it.
        weight_rate: Smooth method: the rate [rad/s] towards a limit at which a joint in
            the limit zone gets its full weighting; below it the weight ramps (C1) from
            none, and a joint leaving the zone is not weighted. 0.05 rad/s is 2.5 % of
            the joint speed limit: small enough to act at once, large enough that a
            joint resting in the zone does not flip its weight on sensor noise.
        allow_base_motion: False keeps the base fixed whatever P_a does: the "fixed
            robot base" of thesis cases 1-3 (section 7.3.1).
        thesis_hierarchy: Thesis method: how the end-effector task sits below an active
            joint-limit task. ``"strict"`` (default): the task Jacobian is projected
            into the null space of the limit task, as the thesis' own hierarchy (2.26)
            does, so the other joints make up for a joint that is driven out of its
            limit zone; ``"printed"``: (4.4) exactly as printed, where ``Nl`` only
            zeroes the active entries of the unconstrained solution and the
            end-effector then misses its twist (docs/slave.md shows both in cases 4-6).
        release_anticipation: Smooth method, with ``limit_acceleration``: the base rule
            sees ``min(P_a, P_a + release_anticipation * (T / 2) dP_a/dt)``, where
            ``T = max_k |qa_k_dot| / amax_k`` is the time the acceleration step needs to
            stop the arm and dP_a/dt the rate of the previous command: 1 is the P_a at
            which a braking arm would stop, 0 the literal rule. The 0.8 rad/s^2 arm
            limit needs up to a second to stop a stretching elbow, so a release at
            P_a = delta_l comes too late (case 4: P_a fell to 0.27 delta_l). 2, not 1:
            after the release the arm keeps a share of the twist while the base ramps
            up, and the operator's twist may still grow; with 1 P_a still dipped to
            0.86-0.88 delta_l in case 7 (docs/slave.md).
        pa_gain: Smooth method, base moving: the P_a task asks ``dP_a/dt >= pa_gain
            (pa_target_ratio delta_h - P_a)`` [1/s], second to the end-effector task (in
            its null space), so the base takes over the stretch. 2 /s closes the gap
            with a 0.5 s time constant, about what the 0.8 rad/s^2 limit allows.
        pa_target_ratio: Smooth method: target of the P_a task, as a multiple of
            delta_h. Below 1, so that P_a settles between delta_l and delta_h and the
            base keeps moving while the command stretches the arm (thesis Fig. 7.5);
            the ascent of P_a by w1 fades out between the target and delta_h for the
            same reason. 0.95 puts the target at 1.11 delta_l.
        pa_speed: Smooth method: the largest arm joint rate [rad/s] the P_a task may
            add; a quarter of the 2 rad/s limit leaves the rest to the task.
    """

    method: Literal["smooth", "thesis"] = "smooth"
    ee_frame: Literal["ee", "flange", "arm_6"] = "ee"
    delta_l: float = _DELTA_L
    delta_h: float = _DELTA_H
    c_alpha: float = 0.5
    kappa1: float = 20.0
    kappa2: float = 0.5
    kappa_limit: float = 0.5
    epsilon: float = 0.15
    delta: float = -0.5
    rank_eps: float = float(np.finfo(np.float32).eps)
    damping_sigma0: float = 0.05
    damping_max: float = 0.05
    weight_floor: float = 0.02
    pa_reference: float = PA_BEST
    thesis_singular_pa: float = 0.2 * _DELTA_L
    thesis_singular_angle: float = 0.15
    thesis_singular_speed: float = 0.2
    limit_acceleration: bool = True
    allow_base_motion: bool = True
    weight_rate: float = 0.05
    thesis_hierarchy: Literal["strict", "printed"] = "strict"
    release_anticipation: float = 2.0
    pa_gain: float = 2.0
    pa_target_ratio: float = 0.95
    pa_speed: float = 0.5

    def validate(self) -> None:
        """Range checks; raises ConfigError naming the key."""
        require(
            self.thesis_hierarchy in ("strict", "printed"),
            "thesis_hierarchy",
            f"must be 'strict' or 'printed', got {self.thesis_hierarchy!r}",
        )
        require(self.weight_rate > 0.0, "weight_rate", f"must be > 0 rad/s, got {self.weight_rate!r}")
        require(self.delta_l > 0.0, "delta_l", f"must be > 0, got {self.delta_l!r}")
        require(
            self.delta_h > self.delta_l,
            "delta_h",
            f"must exceed delta_l = {self.delta_l!r} (hysteresis), got {self.delta_h!r}",
        )
        require(self.c_alpha > 0.0, "c_alpha", f"must be > 0 (4.9), got {self.c_alpha!r}")
        for key in ("kappa1", "kappa2", "kappa_limit", "release_anticipation", "pa_gain", "pa_speed"):
            v = getattr(self, key)
            require(v >= 0.0, key, f"must be >= 0, got {v!r}")
        require(
            self.pa_target_ratio > 0.0,
            "pa_target_ratio",
            f"must be > 0 (a multiple of delta_h), got {self.pa_target_ratio!r}",
        )
        require(self.epsilon > 0.0, "epsilon", f"must be > 0 rad (4.2), got {self.epsilon!r}")
        require(self.delta < 0.0, "delta", f"must be < 0 rad/s (4.3), got {self.delta!r}")
        require(0.0 < self.rank_eps < 1.0, "rank_eps", f"must be in (0, 1), got {self.rank_eps!r}")
        require(
            self.damping_sigma0 >= 0.0,
            "damping_sigma0",
            f"must be >= 0, got {self.damping_sigma0!r}",
        )
        require(self.damping_max >= 0.0, "damping_max", f"must be >= 0, got {self.damping_max!r}")
        require(
            0.0 < self.weight_floor <= 1.0,
            "weight_floor",
            f"must be in (0, 1], got {self.weight_floor!r}",
        )
        require(self.pa_reference > 0.0, "pa_reference", f"must be > 0, got {self.pa_reference!r}")
        require(
            self.thesis_singular_pa >= 0.0,
            "thesis_singular_pa",
            f"must be >= 0, got {self.thesis_singular_pa!r}",
        )
        require(
            self.thesis_singular_angle >= 0.0,
            "thesis_singular_angle",
            f"must be >= 0 rad, got {self.thesis_singular_angle!r}",
        )
        require(
            self.thesis_singular_speed >= 0.0,
            "thesis_singular_speed",
            f"must be >= 0 rad/s, got {self.thesis_singular_speed!r}",
        )

    def packed(self) -> np.ndarray:
        """Return the numeric options as the parameter vector of the compiled step."""
        p = np.zeros(N_PARAMS)
        # a release threshold below any P_a keeps the base fixed (cases 1-3)
        p[P_DELTA_L] = self.delta_l if self.allow_base_motion else -np.inf
        p[P_DELTA_H] = self.delta_h
        p[P_C_ALPHA] = self.c_alpha
        p[P_KAPPA1] = self.kappa1
        p[P_KAPPA2] = self.kappa2
        p[P_KAPPA_LIMIT] = self.kappa_limit
        p[P_EPSILON] = self.epsilon
        p[P_DELTA] = self.delta
        p[P_RANK_EPS] = self.rank_eps
        p[P_SIGMA0] = self.damping_sigma0
        p[P_LAMBDA_MAX] = self.damping_max
        p[P_WEIGHT_FLOOR] = self.weight_floor
        p[P_WEIGHT_RATE] = self.weight_rate
        p[P_PA_REF] = self.pa_reference
        p[P_SING_PA] = self.thesis_singular_pa
        p[P_SING_ANGLE] = self.thesis_singular_angle
        p[P_SING_SPEED] = self.thesis_singular_speed
        p[P_LIMIT_ACC] = 1.0 if self.limit_acceleration else 0.0
        p[P_THESIS_STRICT] = 1.0 if self.thesis_hierarchy == "strict" else 0.0
        p[P_ANTICIPATION] = self.release_anticipation
        p[P_PA_GAIN] = self.pa_gain
        p[P_PA_TARGET] = self.pa_target_ratio * self.delta_h
        p[P_PA_SPEED] = self.pa_speed
        return p
