"""A simulated human operator for thesis case 7 (section 7.3.3), without people.

The task: bring the end-effector to the top of a cylinder diagonally in front of the
robot, far enough that the base has to move, seeing the robot only as the backward
channel shows it (the delayed end-effector pose), through an Omni-sized workspace.

The model is a classic one of human aimed movement: a sequence of discrete
**submovements**, each a minimum-jerk pen trajectory (Flash & Hogan 1985) planned from
what the operator saw ``reaction_time`` ago, covering a fraction ``gain`` of the seen
remaining distance (under-shooting, as people do), with endpoint noise proportional to
the movement (signal-dependent noise, Harris & Wolpert 1998). After each submovement
the operator dwells to watch the robot catch up. When the planned pen target would
leave the workspace, the operator **re-clutches**: releases the button, brings the pen
back to the workspace centre, and presses again. The operator stops, releasing the
clutch, once the seen end-effector is within ``stop_tolerance`` of the target.

The pen-to-robot mapping is the master's ``ee`` mode (4.15): a pen displacement ``d``
in the joystick frame asks for ``k1 R_pen^T d`` in the end-effector frame, so to move the
end-effector by ``w`` in the world the operator moves the pen by
``R_pen R_world_ee^T w / k1``, with ``R_world_ee`` as last seen.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mmteleop.channel import Delivery
from mmteleop.devices.state import CLUTCH_BIT, DeviceState, clip_force
from mmteleop.kinematics import omni_pose
from mmteleop.model import OmniParams, load_robot


@dataclass(frozen=True)
class OperatorSkill:
    """How a simulated operator moves.

    Attributes:
        name: Label.
        reaction_time: Visual reaction and planning time [s] before each submovement.
        gain: Fraction of the seen remaining distance one submovement asks for.
        pen_speed: Mean pen speed of a submovement [m/s].
        dwell: Time [s] spent watching after a submovement before planning again.
        noise: Endpoint noise, standard deviation per metre of movement.
        stop_tolerance: Distance [m] at which the operator declares the task done.
        workspace_margin: Fraction of the workspace half-extent kept free at its edge.
    """

    name: str
    reaction_time: float
    gain: float
    pen_speed: float
    dwell: float
    noise: float
    stop_tolerance: float = 0.03
    workspace_margin: float = 0.1


#: Three operators of different skill, as the thesis had (two new to the system, one
#: with more practice: 24, 25 and 18 s).
OPERATORS: tuple[OperatorSkill, ...] = (
    OperatorSkill("operator 1 (new)", reaction_time=0.35, gain=0.6, pen_speed=0.08, dwell=0.7, noise=0.12),
    OperatorSkill("operator 2 (new)", reaction_time=0.30, gain=0.7, pen_speed=0.07, dwell=0.8, noise=0.10),
    OperatorSkill(
        "operator 3 (practised)",
        reaction_time=0.22,
        gain=0.9,
        pen_speed=0.12,
        dwell=0.4,
        noise=0.04,
        workspace_margin=0.05,
    ),
)


def minimum_jerk(s: float) -> float:
    """Minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` for ``s`` in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


@dataclass
class _Move:
    t0: float
    duration: float
    p0: np.ndarray
    p1: np.ndarray
    clutch: bool

    def at(self, t: float) -> np.ndarray:
        return self.p0 + (self.p1 - self.p0) * minimum_jerk((t - self.t0) / self.duration)


@dataclass
class OperatorLog:
    """What the operator did, for the case 7 metrics.

    Attributes:
        done_time: When the operator saw the task done [s] (``None`` if never).
        reclutches: How many times the clutch was released to recentre the pen.
        submovements: Submovements made.
    """

    done_time: float | None = None
    reclutches: int = 0
    submovements: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)


class SimulatedOperator:
    """A :class:`~mmteleop.devices.state.Device` driven by a model of a person.

    Args:
        target_world: Where the end-effector should go (3,) [m], world frame.
        skill: The operator's parameters.
        k1: The master's position scaling (to invert the mapping).
        seed: Seed of the endpoint noise.
        params: Omni constants (workspace, maximum force, rest pose).
    """

    def __init__(
        self,
        target_world: np.ndarray,
        skill: OperatorSkill,
        k1: float,
        seed: int = 0,
        params: OmniParams | None = None,
    ) -> None:
        self.params = params or load_robot().omni
        self.target = np.asarray(target_world, dtype=float)
        self.skill = skill
        self.k1 = float(k1)
        self.max_force = self.params.max_force
        self._rng = np.random.default_rng(seed)
        self._p_home, self._R_pen = omni_pose(np.zeros(6), self.params)
        # usable half-extent of the workspace box, joystick axes x, y, z
        self._half = 0.5 * np.asarray(self.params.workspace) * (1.0 - skill.workspace_margin)
        self._seen: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, p_ee, R_ee)
        self._move: _Move | None = None
        self._state = "wait"  # wait -> move -> dwell -> ... ; recentre; done
        self._until = skill.reaction_time
        self._clutch = False
        self._pen = self._p_home.copy()
        self.log = OperatorLog()
        self.last_force = np.zeros(3)

    # ------------------------------------------------------------------ perception

    def observe(self, t: float, feedback: Delivery | None) -> None:  # type: ignore[type-arg]
        """Take in what the operator sees at ``t``: the delivered end-effector pose."""
        if feedback is None:
            return
        T = np.asarray(feedback.message.payload.T_world_ee, dtype=float)
        if not np.all(np.isfinite(T)):
            return
        if not self._seen or self._seen[-1][0] < t:
            self._seen.append((t, T[:3, 3].copy(), T[:3, :3].copy()))
        # forget what is older than needed for the reaction time
        horizon = t - 2.0 * self.skill.reaction_time - 0.1
        while len(self._seen) > 2 and self._seen[1][0] < horizon:
            self._seen.pop(0)

    def _percept(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The end-effector as seen ``reaction_time`` before ``t`` (the newest before it)."""
        when = t - self.skill.reaction_time
        best = None
        for ts, p, R in self._seen:
            if ts <= when:
                best = (p, R)
            else:
                break
        return best

    # ------------------------------------------------------------------ device API

    def read(self, t: float) -> DeviceState:
        """The pen at ``t`` (advances the operator's plan)."""
        self._advance(t)
        if self._move is not None:
            self._pen = self._move.at(t)
        return DeviceState(
            t=t,
            position=self._pen.copy(),
            rotation=self._R_pen,
            buttons=CLUTCH_BIT if self._clutch else 0,
        )

    def write_force(self, t: float, force: np.ndarray) -> None:
        """Feel the force (kept for inspection; the model plans from vision)."""
        self.last_force = clip_force(np.asarray(force, dtype=float), self.max_force)

    def close(self) -> None:
        """Nothing to release."""

    # ------------------------------------------------------------------ planning

    def _advance(self, t: float) -> None:
        s = self.skill
        if self._state == "done" or t < self._until:
            return
        if self._state == "move":
            self._state = "dwell"
            self._until = t + s.dwell
            return
        if self._state == "recentre":
            self._clutch = True
            self._state = "wait"
            self._until = t + s.reaction_time
            return
        # wait / dwell over: plan the next submovement from what was seen
        seen = self._percept(t)
        if seen is None:
            self._until = t + 0.05
            return
        p_ee, R_ee = seen
        remaining = self.target - p_ee
        if np.linalg.norm(remaining) < s.stop_tolerance:
            self._state = "done"
            self._clutch = False
            self._move = None
            if self.log.done_time is None:
                self.log.done_time = t
                self.log.events.append((t, "done"))
            return
        self._clutch = True
        want = s.gain * remaining
        d_pen = self._R_pen @ (R_ee.T @ want) / self.k1
        d_pen = d_pen + self._rng.normal(scale=s.noise * np.linalg.norm(d_pen), size=3)
        goal = self._pen + d_pen
        lo, hi = self._p_home - self._half, self._p_home + self._half
        clipped = np.clip(goal, lo, hi)
        if np.linalg.norm(clipped - self._pen) < 0.25 * np.linalg.norm(d_pen):
            # the pen is at the edge: release, bring it back to the centre, press again
            self._clutch = False
            self.log.reclutches += 1
            self.log.events.append((t, "reclutch"))
            self._start_move(t, self._p_home.copy(), clutch=False)
            self._state = "recentre"
            return
        self.log.submovements += 1
        self._start_move(t, clipped, clutch=True)
        self._state = "move"

    def _start_move(self, t: float, goal: np.ndarray, clutch: bool) -> None:
        dist = float(np.linalg.norm(goal - self._pen))
        duration = max(0.25, dist / self.skill.pen_speed)
        self._move = _Move(t, duration, self._pen.copy(), goal, clutch)
        self._until = t + duration
