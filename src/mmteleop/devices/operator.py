"""A simulated human operator for thesis case 7 (section 7.3.3), without people.

The task: bring the end-effector to the top of a cylinder (the thesis': diagonally in
front of the robot, far enough that the base has to move), seeing the robot only as the
backward channel shows it (the delayed end-effector pose), through an Omni-sized
workspace. docs/case7.md describes the model and its figures.

The model is a closed loop on what the operator sees, built from a classic account of
human aimed movement: discrete **submovements**, each a minimum-jerk pen trajectory
(Flash & Hogan 1985), planned from the view ``reaction_time`` old, covering a fraction
``gain`` of the seen remaining distance, with endpoint noise proportional to the
movement (signal-dependent noise, Harris & Wolpert 1998).

The operator knows the mapping the master applies (thesis (4.13), (4.15) in the ``ee``
frame): with the clutch pressed at pen ``p0`` while the end-effector was seen at ``E0``,
the end-effector comes to rest at ``E0 + k1 R_we R_pen^T (p - p0)``. So to move it by
``w`` in the world the pen moves by ``R_pen R_we^T w / k1``, ``R_we`` as last seen; the
direction mapping follows the end-effector's orientation whatever the target's bearing
(ahead, to the side, behind).

One clutch session (a *stroke*):

1. **position** the pen with the clutch released. A practised operator
   (``preposition = 1``) puts it on the far side of the workspace from where the move
   will go, so the stroke can use the whole chord of the workspace box; a new one
   (``preposition = 0``) brings it back to the centre and runs into the edge after half
   the chord.
2. **press** once the view has shown the robot at rest (see *rest*), so the master's
   start pose ``E0`` is where the robot really is.
3. **move** the pen towards where the target asks, stopped by the workspace edge.
4. **watch**. A stroke that hit the edge is a transport stroke: the operator releases
   (a **re-clutch**) once the view shows the robot has covered ``release_fraction`` of
   what the stroke asked for (or has come to rest), and starts again at 1. A stroke that
   fitted is a fine approach: the operator waits for rest, then either declares done or
   plans a correction from the resting view (with the clutch still pressed when the
   correction fits in the workspace).

**Rest**: the view (``reaction_time`` old) has stayed inside a ball of radius
``rest_radius`` for ``rest_window`` seconds, as a person watching for the robot to stop
would judge it. With the master's integrator (4.13) the robot comes to rest exactly at
the pen's goal, so a resting view is where the robot is.

**Done**: the view is at rest and within ``stop_tolerance`` (:data:`STOP_TOLERANCE`,
one stated tolerance for the operator and for the case-7 metrics) of the target, less
``rest_radius`` for the creep a resting view may still hide. The
operator then releases the clutch (the robot holds still) and stops. The metrics
(:mod:`mmteleop.experiments.case7`) check independently, from the recorded true
end-effector pose, that it was within the tolerance then and stayed there.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from mmteleop.channel import Delivery
from mmteleop.devices.state import CLUTCH_BIT, DeviceState, clip_force
from mmteleop.errors import ConfigError
from mmteleop.kinematics import omni_pose
from mmteleop.model import OmniParams, load_robot

#: The case-7 stop tolerance [m]: the end-effector counts as on the cylinder's top when
#: it is this close to the goal point above its centre (a third of the 0.1 m radius).
STOP_TOLERANCE = 0.03

#: How often the operator's view takes in a new image of the robot [s] (the master runs
#: at 1 kHz; a person's view is far coarser, and the rest test needs no more).
VIEW_PERIOD = 0.01

#: How long [s] an operator waits to see the robot answer a submovement before judging
#: it at rest anyway (a move too small to see; the channel's round trip is at most 2 s).
RESPONSE_TIMEOUT = 3.0

#: How often a waiting operator looks again at the view to decide [s].
DECISION_PERIOD = 0.02


@dataclass(frozen=True)
class OperatorSkill:
    """How a simulated operator moves (docs/case7.md, "Skill parameters").

    Attributes:
        name: Label.
        reaction_time: Visual reaction and planning time [s]: plans use the view this old.
        gain: Fraction of the seen remaining distance one submovement asks for.
        pen_speed: Mean pen speed of a submovement [m/s].
        dwell: Time [s] after a submovement before the operator judges the view again.
        noise: Endpoint noise, standard deviation per metre of movement (each axis).
        preposition: How far [0, 1] the pen is placed towards the far side of the
            workspace before a stroke (1: the whole chord is available; 0: from the centre).
        release_fraction: Part of a transport stroke the view must show covered before
            the operator re-clutches.
        rest_window: How long [s] the view must stay still to count as at rest.
        rest_radius: How still [m]: the view stays inside a ball this size.
        stop_tolerance: The task's tolerance [m]: the operator declares done when the
            resting view is within ``stop_tolerance - rest_radius`` of the target.
        workspace_margin: Fraction of the workspace half-extent kept free at its edge.
    """

    name: str
    reaction_time: float
    gain: float
    pen_speed: float
    dwell: float
    noise: float
    preposition: float = 0.0
    release_fraction: float = 0.8
    rest_window: float = 1.0
    rest_radius: float = 0.004
    stop_tolerance: float = STOP_TOLERANCE
    workspace_margin: float = 0.1

    def validate(self) -> None:
        """Range checks.

        Raises:
            ConfigError: A parameter outside its range (the message names it).
        """
        positive = ("reaction_time", "gain", "pen_speed", "rest_window", "rest_radius", "stop_tolerance")
        for key in positive:
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"operator.{key}", f"expected a finite number > 0, got {v!r}")
        for key in ("dwell", "noise"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"operator.{key}", f"expected a finite number >= 0, got {v!r}")
        if not (0.0 <= self.preposition <= 1.0):
            raise ConfigError(
                "operator.preposition", f"expected a fraction in [0, 1], got {self.preposition!r}"
            )
        for key in ("release_fraction", "workspace_margin"):
            v = getattr(self, key)
            if not (0.0 <= v < 1.0):
                raise ConfigError(f"operator.{key}", f"expected a fraction in [0, 1), got {v!r}")
        if self.rest_radius >= self.stop_tolerance:
            raise ConfigError(
                "operator.rest_radius",
                f"expected less than stop_tolerance ({self.stop_tolerance!r} m), got {self.rest_radius!r}",
            )


#: Three operators of different skill, as the thesis had: two new to the system, one
#: with more practice (thesis: 24, 25 and 18 s; four re-references for operator 1, one
#: for operator 3). Practice shows as shorter reactions, braver and more accurate
#: submovements, a faster hand, and strokes planned to use the whole workspace.
OPERATORS: tuple[OperatorSkill, ...] = (
    OperatorSkill(
        "operator 1 (new)",
        reaction_time=0.35,
        gain=0.8,
        pen_speed=0.07,
        dwell=0.6,
        noise=0.12,
        preposition=0.0,
        release_fraction=0.7,
        workspace_margin=0.15,
    ),
    OperatorSkill(
        "operator 2 (new)",
        reaction_time=0.30,
        gain=0.85,
        pen_speed=0.08,
        dwell=0.5,
        noise=0.10,
        preposition=0.3,
        release_fraction=0.75,
        workspace_margin=0.12,
    ),
    OperatorSkill(
        "operator 3 (practised)",
        reaction_time=0.22,
        gain=0.95,
        pen_speed=0.12,
        dwell=0.3,
        noise=0.04,
        preposition=1.0,
        release_fraction=0.85,
        workspace_margin=0.05,
    ),
)


def minimum_jerk(s: float) -> float:
    """Minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` for ``s`` in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def box_chord(centre: np.ndarray, half: np.ndarray, start: np.ndarray, direction: np.ndarray) -> float:
    """How far [m] from ``start`` along the unit ``direction`` stays inside the box.

    The box is ``centre +- half`` (axis-aligned); ``start`` must lie inside it.
    """
    lo, hi = centre - half, centre + half
    reach = np.inf
    for i in range(3):
        u = direction[i]
        if u > 1e-12:
            reach = min(reach, (hi[i] - start[i]) / u)
        elif u < -1e-12:
            reach = min(reach, (lo[i] - start[i]) / u)
    return float(max(reach, 0.0))


@dataclass
class _Move:
    t0: float
    duration: float
    p0: np.ndarray
    p1: np.ndarray

    def at(self, t: float) -> np.ndarray:
        return self.p0 + (self.p1 - self.p0) * minimum_jerk((t - self.t0) / self.duration)


@dataclass
class OperatorLog:
    """What the operator did, for the case 7 metrics.

    Attributes:
        done_time: When the operator declared the task done [s] (``None`` if never):
            its view was at rest within the stop tolerance of the target.
        reclutches: Clutch releases to reposition the pen (re-references).
        submovements: Pen submovements made with the clutch pressed.
        strokes: Clutch sessions (presses).
        stop_tolerance: The tolerance [m] the operator judged "done" by.
        events: ``(t, what)`` of each press, release, submovement, rest and done.
    """

    done_time: float | None = None
    reclutches: int = 0
    submovements: int = 0
    strokes: int = 0
    stop_tolerance: float = STOP_TOLERANCE
    events: list[tuple[float, str]] = field(default_factory=list)


class SimulatedOperator:
    """A :class:`~mmteleop.devices.state.Device` driven by a model of a person.

    Args:
        target_world: Where the end-effector should go (3,) [m], world frame.
        skill: The operator's parameters.
        k1: The master's position scaling (the operator's model of the mapping).
        seed: Seed of the endpoint noise.
        params: Omni constants (workspace, maximum force, rest pose).

    Raises:
        ConfigError: A target that is not 3 finite numbers, ``k1 <= 0`` or a bad skill.
    """

    def __init__(
        self,
        target_world: np.ndarray,
        skill: OperatorSkill,
        k1: float,
        seed: int = 0,
        params: OmniParams | None = None,
    ) -> None:
        target = np.asarray(target_world, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ConfigError("scene.target", f"expected 3 finite numbers [m], got {target_world!r}")
        if not (np.isfinite(k1) and k1 > 0):
            raise ConfigError("master.k1", f"expected a finite number > 0, got {k1!r}")
        skill.validate()
        self.params = params or load_robot().omni
        self.target = target
        self.skill = skill
        self.k1 = float(k1)
        self.max_force = self.params.max_force
        self._rng = np.random.default_rng(seed)
        self._p_home, self._R_pen = omni_pose(np.zeros(6), self.params)
        # usable half-extent of the workspace box, joystick axes x, y, z
        self._half = 0.5 * np.asarray(self.params.workspace, dtype=float) * (1.0 - skill.workspace_margin)
        self._seen_t: list[float] = []
        self._seen_p: list[np.ndarray] = []
        self._seen_R: list[np.ndarray] = []
        self._move: _Move | None = None
        # position -> press -> move -> watch -> (move | position | done)
        self._state = "start"
        self._until = skill.reaction_time
        self._clutch = False
        self._pen = self._p_home.copy()
        self._press_pen = self._pen.copy()
        self._press_ee = np.zeros(3)
        self._stroke_world = 0.0  # |world displacement| the current stroke asks for
        self._transport = False  # whether the current stroke was stopped by the edge
        self._goal_world = np.zeros(3)  # where the current stroke brings the ee to rest
        self._sub_t = 0.0  # when the current submovement began
        self._sub_view = np.zeros(3)  # the view it was planned from
        self._responded = False  # whether the view has shown the robot answer it
        self.log = OperatorLog(stop_tolerance=skill.stop_tolerance)
        self.last_force = np.zeros(3)

    # ------------------------------------------------------------------ perception

    def observe(self, t: float, feedback: Delivery | None) -> None:  # type: ignore[type-arg]
        """Take in what the operator sees at ``t``: the delivered end-effector pose."""
        if feedback is None:
            return
        if self._seen_t and t - self._seen_t[-1] < VIEW_PERIOD - 1e-9:
            return
        T = np.asarray(feedback.message.payload.T_world_ee, dtype=float)
        if not np.all(np.isfinite(T)):
            return
        self._seen_t.append(t)
        self._seen_p.append(T[:3, 3].copy())
        self._seen_R.append(T[:3, :3].copy())
        # forget what is older than the rest test and the reaction time need
        horizon = t - self.skill.reaction_time - self.skill.rest_window - 0.1
        drop = bisect.bisect_left(self._seen_t, horizon) - 1
        if drop > 0:
            del self._seen_t[:drop], self._seen_p[:drop], self._seen_R[:drop]

    def _percept(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The end-effector (position, rotation) as seen ``reaction_time`` before ``t``."""
        i = bisect.bisect_right(self._seen_t, t - self.skill.reaction_time) - 1
        if i < 0:
            return None
        return self._seen_p[i], self._seen_R[i]

    def seen_at_rest(self, t: float) -> bool:
        """Whether the view (``reaction_time`` old) stayed still for ``rest_window``.

        Still: every view in the window lies within ``rest_radius`` of the newest one.
        """
        s = self.skill
        when = t - s.reaction_time
        i1 = bisect.bisect_right(self._seen_t, when) - 1
        if i1 < 0 or self._seen_t[0] > when - s.rest_window:
            return False  # not watched long enough yet
        i0 = bisect.bisect_left(self._seen_t, when - s.rest_window)
        pts = np.asarray(self._seen_p[i0 : i1 + 1])
        return bool(np.max(np.linalg.norm(pts - pts[-1], axis=1)) <= s.rest_radius)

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

    def _pen_for(self, world: np.ndarray, R_we: np.ndarray) -> np.ndarray:
        """Pen displacement (joystick frame) that moves the ee by ``world`` (inverse of (4.15))."""
        return self._R_pen @ (R_we.T @ world) / self.k1

    def _event(self, t: float, what: str) -> None:
        self.log.events.append((round(t, 4), what))

    def _advance(self, t: float) -> None:
        if self._state == "done" or t < self._until:
            return
        if self._move is not None and t < self._move.t0 + self._move.duration:
            return
        seen = self._percept(t)
        if seen is None:
            self._until = t + DECISION_PERIOD
            return
        p_ee, R_ee = seen
        state = self._state
        if state == "start":
            self._position(t, p_ee, R_ee)
        elif state == "position":
            self._await_press(t, p_ee, R_ee)
        elif state == "move":
            self._state = "watch"
            self._until = t + self.skill.dwell
        elif state == "watch":
            self._watch(t, p_ee, R_ee)

    def _position(self, t: float, p_ee: np.ndarray, R_ee: np.ndarray) -> None:
        """Clutch released: place the pen for the next stroke, then wait to press."""
        s = self.skill
        need = self._pen_for(self.target - p_ee, R_ee)
        dist = float(np.linalg.norm(need))
        start = self._p_home.copy()
        if dist > 1e-9 and s.preposition > 0.0:
            u = need / dist
            # the chord through the centre is the longest in its direction (a box is
            # centrally symmetric): start behind the centre by half of what is needed
            half_chord = box_chord(self._p_home, self._half, self._p_home, u)
            start = self._p_home - s.preposition * min(half_chord, 0.5 * dist) * u
        self._start_move(t, start)
        self._state = "position"

    def _await_press(self, t: float, p_ee: np.ndarray, R_ee: np.ndarray) -> None:
        """Press once the view shows the robot at rest, then make the stroke."""
        if not self.seen_at_rest(t):
            self._until = t + DECISION_PERIOD
            return
        self._clutch = True
        self.log.strokes += 1
        self._press_pen = self._pen.copy()
        self._press_ee = p_ee.copy()
        self._event(t, "press")
        if not self._submove(t, p_ee, R_ee):
            # nothing to ask for from here: watch, then correct or re-clutch
            self._transport, self._responded = False, True
            self._state = "watch"
            self._until = t + self.skill.dwell

    def _submove(self, t: float, p_ee: np.ndarray, R_ee: np.ndarray) -> bool:
        """Plan a submovement towards the target from the view; False if the pen is stuck at the edge."""
        s = self.skill
        want = self._pen_for(s.gain * (self.target - p_ee), R_ee)
        want = want + self._rng.normal(scale=s.noise * float(np.linalg.norm(want)), size=3)
        dist = float(np.linalg.norm(want))
        if dist < 1e-9:
            return False
        u = want / dist
        reach = box_chord(self._p_home, self._half, self._pen, u)
        step = min(dist, reach)
        if step < 0.1 * dist and step < 0.005:
            return False  # nothing left of the workspace in that direction
        self._transport = step < dist
        goal_world = self._press_ee_goal(self._pen + step * u, R_ee)
        self._stroke_world = float(np.linalg.norm(goal_world - p_ee))
        self._goal_world = goal_world
        self._sub_t, self._sub_view, self._responded = t, p_ee.copy(), False
        self.log.submovements += 1
        self._event(t, "submovement")
        self._start_move(t, self._pen + step * u)
        self._state = "move"
        return True

    def _press_ee_goal(self, pen: np.ndarray, R_ee: np.ndarray) -> np.ndarray:
        """Where the ee comes to rest with the pen at ``pen`` (the operator's model of (4.13))."""
        return self._press_ee + self.k1 * (R_ee @ (self._R_pen.T @ (pen - self._press_pen)))

    def _watch(self, t: float, p_ee: np.ndarray, R_ee: np.ndarray) -> None:
        """After a submovement: re-clutch, correct, or declare done."""
        s = self.skill
        if not self._responded:
            # the robot answers a pen move only after the round trip of the channel:
            # wait to see it move before judging whether it has stopped
            moved = float(np.linalg.norm(p_ee - self._sub_view)) > 2.0 * s.rest_radius
            self._responded = moved or t - self._sub_t > RESPONSE_TIMEOUT
        rest = self._responded and self.seen_at_rest(t)
        if self._transport:
            left = float(np.linalg.norm(self._goal_world - p_ee))
            if rest or left <= (1.0 - s.release_fraction) * self._stroke_world:
                self._release(t, p_ee, R_ee)
            else:
                self._until = t + DECISION_PERIOD
            return
        if not rest:
            self._until = t + DECISION_PERIOD
            return
        # done only with room for the creep the view may still hide: at rest means the
        # view moved less than rest_radius over the window, so the robot is that close
        if np.linalg.norm(self.target - p_ee) <= s.stop_tolerance - s.rest_radius:
            self._clutch = False
            self._move = None
            self._state = "done"
            self.log.done_time = t
            self._event(t, "done")
            return
        if not self._submove(t, p_ee, R_ee):
            self._release(t, p_ee, R_ee)

    def _release(self, t: float, p_ee: np.ndarray, R_ee: np.ndarray) -> None:
        """Let go of the clutch to reposition the pen (a re-clutch)."""
        self._clutch = False
        self.log.reclutches += 1
        self._event(t, "release")
        self._position(t, p_ee, R_ee)

    def _start_move(self, t: float, goal: np.ndarray) -> None:
        dist = float(np.linalg.norm(goal - self._pen))
        duration = max(0.25, dist / self.skill.pen_speed)
        self._move = _Move(t, duration, self._pen.copy(), goal.copy())
        self._until = t + duration
