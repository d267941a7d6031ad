"""Case 7 (thesis 7.3.3): the simulated operators and the honest completion rule.

Completion is judged from the recorder's true end-effector pose, never from what the
operator's delayed view said. The closed-loop runs use several cylinder placements (the
thesis' one, one to the side, one behind) and a different seed on each, the kinematic
plant for the set, and one MuJoCo and one ordered-channel run.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mmteleop.channel import Delivery, Message
from mmteleop.control.master import MasterConfig, MasterController
from mmteleop.control.messages import SlaveFeedback
from mmteleop.devices.operator import (
    OPERATORS,
    STOP_TOLERANCE,
    OperatorSkill,
    SimulatedOperator,
    box_chord,
)
from mmteleop.devices.state import CLUTCH_BIT, DeviceState
from mmteleop.errors import ConfigError
from mmteleop.experiments.case7 import completion, task_metrics
from mmteleop.experiments.cases import CASES, CYLINDER_PLACEMENTS, case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

KIN = "plant.kind=kinematic"
#: After the operator's done, keep running this long [s] to see the robot stay put.
HOLD_AFTER = 8.0


def _feedback(T: np.ndarray) -> Delivery:
    fb = SlaveFeedback(q=np.zeros(10), T_world_ee=T, base_moving=False, manipulability=0.05)
    return Delivery(Message(seq=0, t_send=0.0, payload=fb), age=0.0)


def _pose(rng: np.random.Generator) -> np.ndarray:
    """A random rigid transform (rotation from a random unit quaternion)."""
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.normal(size=3)
    return T


# ---------------------------------------------------------------- the completion rule


def _track(dist_at: list[tuple[float, float]], n: int = 2001, dt: float = 0.01):
    """Times and ee positions whose distance to the origin follows ``dist_at`` (piecewise)."""
    t = np.arange(n) * dt
    d = np.interp(t, [a for a, _ in dist_at], [b for _, b in dist_at])
    return t, np.stack([d, np.zeros(n), np.zeros(n)], axis=1)


def test_completion_needs_the_true_end_effector_within_tolerance_at_and_after_done():
    target = np.zeros(3)
    tol = STOP_TOLERANCE
    t, p = _track([(0.0, 1.0), (10.0, 0.01), (20.0, 0.01)])
    ok = completion(t, p, target, 12.0, tol)
    assert ok["completed"] and ok["status"] == "completed"
    assert ok["distance_at_completion"] == pytest.approx(0.01)
    # "done" while the robot is still 0.11 m away: not completed, the report says how far
    early = completion(*_track([(0.0, 1.0), (10.0, 0.11), (20.0, 0.0)]), target, 10.0, tol)
    assert not early["completed"] and "0.110 m from the target" in early["status"]
    # within tolerance at done, but drifting out afterwards
    drift = completion(*_track([(0.0, 1.0), (10.0, 0.0), (20.0, 0.05)]), target, 10.0, tol)
    assert not drift["completed"] and "left the tolerance" in drift["status"]
    never = completion(t, p, target, None, tol)
    assert not never["completed"] and "never declared done" in never["status"]


def test_task_metrics_report_no_completion_time_for_a_false_done():
    t, p = _track([(0.0, 1.0), (10.0, 0.2), (20.0, 0.2)])
    data = {"t": t, "ee_pos": p, "clutch": np.ones_like(t), "q": np.zeros((t.size, 10))}
    m = task_metrics(data, np.zeros(3), 15.0)
    assert m["operator_done_time"] == 15.0 and m["completion_time"] is None and not m["completed"]
    assert m["stop_tolerance"] == STOP_TOLERANCE


# ---------------------------------------------------------------- pieces of the model


def test_box_chord_matches_a_walk_along_the_line():
    rng = np.random.default_rng(4)
    centre, half = np.array([0.1, -0.2, 0.05]), np.array([0.08, 0.06, 0.035])
    for _ in range(50):
        start = centre + half * rng.uniform(-1, 1, size=3)
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        L = box_chord(centre, half, start, u)
        s = np.linspace(0.0, 0.5, 50001)
        inside = np.all(np.abs(start + s[:, None] * u - centre) <= half + 1e-12, axis=1)
        assert L == pytest.approx(s[np.argmin(inside)] if not inside.all() else 0.5, abs=2e-5)


def test_operator_pen_move_is_what_the_master_maps_to_the_wanted_world_move():
    """The operator's inverse of (4.15) against the master's own desired change."""
    rng = np.random.default_rng(7)
    op = SimulatedOperator(np.zeros(3), OPERATORS[2], k1=5.0)
    R_pen = op._R_pen
    for _ in range(5):
        T = _pose(rng)
        w = rng.normal(scale=0.3, size=3)  # wanted ee displacement, world frame
        d = op._pen_for(w, T[:3, :3])
        master = MasterController(MasterConfig(k1=5.0, k3=0.5, k4=0.75, frame="ee"))
        p0 = op._p_home
        master.step(0.0, DeviceState(t=0.0, position=p0, rotation=R_pen, buttons=CLUTCH_BIT), _feedback(T))
        out = master.step(
            0.001, DeviceState(t=0.001, position=p0 + d, rotation=R_pen, buttons=CLUTCH_BIT), _feedback(T)
        )
        np.testing.assert_allclose(T[:3, :3] @ out.desired_change, w, atol=1e-9)


def test_rest_needs_the_view_still_for_the_whole_window():
    skill = OPERATORS[0]
    op = SimulatedOperator(np.zeros(3), skill, k1=5.0)
    T = np.eye(4)
    t = 0.0
    while t < 3.0:  # moving at 0.1 m/s: never at rest
        T[0, 3] = 0.1 * t
        op.observe(t, _feedback(T.copy()))
        assert not op.seen_at_rest(t)
        t += 0.001
    t_stop = t
    while t < t_stop + skill.reaction_time + skill.rest_window + 0.1:
        op.observe(t, _feedback(T.copy()))
        at_rest = op.seen_at_rest(t)
        # at rest once the window of the view (reaction_time old) holds only poses within
        # rest_radius of the last: from rest_radius / 0.1 m/s before the stop on (to one
        # view period either way)
        edge = t - skill.reaction_time - skill.rest_window - (t_stop - skill.rest_radius / 0.1)
        if abs(edge) > 0.015:
            assert at_rest == (edge > 0), edge
        t += 0.001
    assert op.seen_at_rest(t - 0.001)


@pytest.mark.parametrize(
    ("change", "field"),
    [({"gain": -1.0}, "operator.gain"), ({"preposition": 1.5}, "operator.preposition"),
     ({"release_fraction": 1.0}, "operator.release_fraction"), ({"noise": float("nan")}, "operator.noise")],
)  # fmt: skip
def test_bad_skill_names_the_field(change, field):
    with pytest.raises(ConfigError, match=rf"configuration '{field}': expected"):
        SimulatedOperator(np.zeros(3), replace(OPERATORS[0], **change), k1=5.0)


def test_bad_target_names_the_field():
    with pytest.raises(ConfigError, match=r"'scene.target': expected 3 finite numbers"):
        SimulatedOperator(np.array([1.0, np.nan, 0.5]), OPERATORS[0], k1=5.0)


def test_placements_are_1p5_to_2p8_m_away_in_different_directions():
    dist = {k: float(np.hypot(*v)) for k, v in CYLINDER_PLACEMENTS.items()}
    assert all(1.5 <= d <= 2.8 for d in dist.values()), dist
    bearings = sorted(np.degrees(np.arctan2(y, x)) for x, y in CYLINDER_PLACEMENTS.values())
    assert min(bearings) < -90 and max(bearings) > 90  # behind on both sides
    assert CASES["case7_op1"]["scene"]["cylinder"][:2] == list(CYLINDER_PLACEMENTS["thesis"])


# ---------------------------------------------------------------- closed-loop runs


def _run(
    op: int, placement: str, seed: int, extra: tuple[str, ...] = (KIN,), skill: OperatorSkill | None = None
):
    """One case-7 run, ended ``HOLD_AFTER`` s after the operator's done; (metrics, operator)."""
    x, y = CYLINDER_PLACEMENTS[placement]
    overrides = [
        f"scene.cylinder=[{x},{y},0.1]",
        f"device.seed={seed}",
        f"device.end_after_done={HOLD_AFTER}",
    ]
    overrides += extra
    config = run_config_from_dict(case_tables(f"case7_op{op}"), overrides)
    target = np.asarray(config.scene.target())
    device = None
    if skill is not None:
        device = SimulatedOperator(target, skill, k1=config.master.k1, seed=seed)
    session = Session(config, device=device)
    operator = session.device
    data = session.run().arrays()  # ends HOLD_AFTER s after the done (device.end_after_done)
    return task_metrics(data, target, operator.log.done_time), operator


#: (placement, seed): the thesis' one, sideways and behind, a different seed on each.
SET = (("thesis", 1), ("left", 2), ("behind-right", 3))


@pytest.fixture(scope="module")
def runs():
    return {(place, op): _run(op, place, seed) for place, seed in SET for op in (1, 2, 3)}


@pytest.mark.parametrize(("place", "seed"), SET)
@pytest.mark.parametrize("op", [1, 2, 3])
def test_every_operator_truly_completes(runs, place, seed, op):
    m, operator = runs[(place, op)]
    assert m["completed"], (place, op, m["status"])
    assert m["distance_at_completion"] <= STOP_TOLERANCE
    assert m["max_distance_after_completion"] <= STOP_TOLERANCE  # and it stays there
    assert m["final_distance"] <= STOP_TOLERANCE
    assert m["completion_time"] == operator.log.done_time < CASES[f"case7_op{op}"]["duration"]
    assert m["reclutches"] == operator.log.reclutches  # the recorder's count, the operator's log
    assert m["base_travel"] > 0.3  # out of the arm's reach: the base had to move


@pytest.mark.parametrize(("place", "seed"), SET)
def test_the_practised_operator_reclutches_least_and_finishes_first(runs, place, seed):
    """Thesis 7.3.3: operator 3 (practised) 18 s and one re-reference; operator 1 24 s, four."""
    m = {op: runs[(place, op)][0] for op in (1, 2, 3)}
    assert m[3]["reclutches"] < min(m[1]["reclutches"], m[2]["reclutches"]), place
    assert m[3]["completion_time"] < min(m[1]["completion_time"], m[2]["completion_time"]), place


def test_thesis_placement_reclutch_counts_are_thesis_like(runs):
    """The thesis: four re-references for operator 1, one for operator 3."""
    assert runs[("thesis", 3)][0]["reclutches"] <= 2
    assert runs[("thesis", 1)][0]["reclutches"] >= 3


def test_a_premature_done_is_not_a_completion():
    """An operator that calls 0.4 m "done": the recorder, not the operator, decides."""
    sloppy = replace(OPERATORS[2], stop_tolerance=0.4)
    m, operator = _run(3, "thesis", 1, skill=sloppy)
    assert operator.log.done_time is not None
    assert not m["completed"] and m["completion_time"] is None
    assert m["distance_at_completion"] > STOP_TOLERANCE
    assert "not completed" in m["status"]


@pytest.mark.parametrize(
    ("op", "place", "extra"),
    [
        (3, "right", (KIN, "link.channel.policy=ordered")),  # another delivery policy
        (1, "ahead-right", ("plant.kind=mujoco",)),  # the physics plant
    ],
)
def test_operators_complete_on_other_plants_and_policies(op, place, extra):
    m, _ = _run(op, place, 5, extra)
    assert m["completed"], m["status"]
    assert m["max_distance_after_completion"] <= STOP_TOLERANCE
