"""Seeded fault campaigns: random sessions, each checked at every tick (docs/campaign.md).

Session ``i`` of campaign seed ``S`` draws its whole run configuration from the
generator seeded with ``(S, i)`` (:func:`draw_config`): a random operator
(devices/random_input.py), the link's delay, jitter, loss, duplication and policy, the
slave's method and base, the plant, the periods, the watchdog, the passivity layer. It
runs headless, logged at every physics step, and :mod:`mmteleop.experiments.invariants`
judges every row. A failing session is written as its run configuration, which
``mmteleop run`` replays exactly; the campaign writes a table of every session and a
summary.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.experiments.invariants import CHECKS, Limits, Violation, check_run
from mmteleop.experiments.pool import run_pool
from mmteleop.model import load_robot
from mmteleop.runtime.config import RunConfig, dump_run_config, run_config_from_dict
from mmteleop.runtime.session import run_session

#: Slave periods [s] drawn from (1 kHz down to the 100 Hz DESIGN.md allows).
SLAVE_PERIODS = (0.001, 0.002, 0.005, 0.01)
#: Share of sessions whose forward path loses 90-99 % of the commands: a master the
#: slave hears only now and then, so the watchdog's silence rule trips (a longer
#: silence than the timeout is then likely within a session).
SILENT_SHARE = 0.15
#: The passivity layer's modes (``link.passivity``), drawn alike.
PASSIVITY = ("off", "observe", "tdpa")
#: Share of the sessions with the layer that take fast gains k3 ~ U(FAST_K3) whatever
#: the delay (the thesis' fast k3 = 2 and beyond): past the delayed loop's boundary, so
#: the dampers have work to do.
FAST_SHARE, FAST_K3 = 0.5, (1.5, 4.0)


def draw_config(seed: int, index: int, duration: float = 3.0) -> RunConfig:
    """Session ``index``'s configuration in campaign ``seed``.

    ``duration`` [s] is the operator's part: the run is longer by the largest round trip,
    so that every session has ``duration`` of commands reaching the slave and of their
    feedback reaching the master (and a saved session passes ``mmteleop run``'s check
    that the run outlasts its round trip).
    """
    rng = np.random.default_rng([int(seed), int(index)])
    u = rng.uniform
    silent = bool(rng.random() < SILENT_SHARE)
    delay = u(0.0, 3.0) if rng.random() < 0.7 else 0.0
    jitter = u(0.0, 0.5) if rng.random() < 0.6 else 0.0
    channel: dict[str, Any] = {
        "delay": delay,
        "jitter": jitter,
        "loss": u(0.9, 0.99) if silent else u(0.0, 0.5),
        "duplicate": u(0.0, 0.5),
        "policy": str(rng.choice(["ordered", "thesis"])),
        "seed": int(rng.integers(2**31)),
    }
    mode = "both" if silent or rng.random() < 0.7 else "feedback"
    rt_max = (2.0 if mode == "both" else 1.0) * (delay + jitter)
    round_trip = 2.0 * delay if mode == "both" else delay
    k3 = u(0.5, 5.0) / (1.0 + round_trip)  # up to 2.5x the thesis 2 /s: the limits bind
    # the layer from a stream of its own: every other part is drawn as before it existed
    layer = np.random.default_rng([int(seed), int(index), 1])
    passivity = str(layer.choice(PASSIVITY))
    if passivity != "off" and layer.random() < FAST_SHARE:
        k3 = layer.uniform(*FAST_K3)
    sp = float(rng.choice(SLAVE_PERIODS))
    model = load_robot()
    q0: list[float] = []
    if rng.random() < 0.5:  # anywhere inside the arm's limits, 0.2 rad off them
        arm = u(model.q_lower[3:] + 0.2, model.q_upper[3:] - 0.2)
        q0 = [float(x) for x in (*u(-1.0, 1.0, 2), u(-np.pi, np.pi), *arm)]
    tables: dict[str, Any] = {
        "name": f"campaign-{seed}-{index:05d}",
        "duration": round(duration + rt_max, 3),
        "q0": q0,
        "rates": {"slave_period": sp, "log_period": 0.001},
        "master": {
            "k1": u(2.0, 10.0),
            "k3": k3,
            "k4": 1.5 * k3,
            "frame": str(rng.choice(["ee", "base", "world"])),
        },
        "slave": {
            "method": str(rng.choice(["smooth", "thesis"])),
            "allow_base_motion": bool(rng.random() < 0.5),
        },
        "plant": {"kind": "mujoco" if rng.random() < 0.75 else "kinematic"},
        "link": {"mode": mode, "channel": channel, "passivity": passivity},
        "device": {"input": "random", "seed": int(rng.integers(2**31))},
        "watchdog": {"timeout": u(max(0.02, 2.0 * sp), 0.3)},
    }
    return run_config_from_dict(tables)


@dataclass(frozen=True)
class SessionResult:
    """One checked session.

    Attributes:
        index: Its index in the campaign; ``name`` its run name.
        wall: Wall time [s] to build, run and check it.
        simulated: Simulated time [s] run.
        violations: Each broken invariant's first violation.
        error: What the run raised, if it did ("" if not).
        exercised: Share of rows with the watchdog holding, the master holding, the
            clutch held, the base moving, the pen not finite and the passivity layer's
            dampers dissipating (0 without them): what the session tried.
        config_toml: The run configuration, kept only for a failing session.
    """

    index: int
    name: str
    wall: float
    simulated: float
    violations: tuple[Violation, ...]
    error: str
    exercised: dict[str, float]
    config_toml: str = ""

    @property
    def failed(self) -> bool:
        """Whether an invariant broke or the run raised."""
        return bool(self.violations or self.error)


def run_one(
    seed: int, index: int, duration: float = 3.0, limits: Mapping[str, object] | None = None
) -> SessionResult:
    """Draw, run and check session ``index`` of campaign ``seed``.

    Args:
        seed: The campaign's seed.
        index: The session's index in it.
        duration: Operator time [s] (:func:`draw_config`).
        limits: :class:`~mmteleop.experiments.invariants.Limits` fields to replace
            (stricter checks; a planted failure in the tests).
    """
    t0 = time.perf_counter()
    config = draw_config(seed, index, duration)
    lim = Limits.of(config, **dict(limits or {}))
    violations: tuple[Violation, ...] = ()
    error, simulated, exercised = "", 0.0, {}
    try:
        _, d = run_session(config)
    except Exception as e:  # noqa: BLE001 - a run that raises is a finding, kept
        error = f"{type(e).__name__}: {e}"
    else:
        violations = tuple(check_run(d, lim))
        simulated = len(d["t"]) * config.rates.physics_dt
        exercised = {
            "watchdog": float(np.mean(d["watchdog"] == 1.0)),
            "master_hold": float(np.mean(d["master_hold"] == 1.0)),
            "clutch": float(np.mean(d["clutch"] == 1.0)),
            "base_moving": float(np.mean(d["base_moving"] == 1.0)),
            "pen_not_finite": float(np.mean(~np.isfinite(d["pen_pos"]).all(axis=1))),
            "damping": float(np.mean(d["tdpa_power"].sum(axis=1) > 0.0)) if "tdpa_power" in d else 0.0,
        }
    toml = dump_run_config(config) if violations or error else ""
    wall = time.perf_counter() - t0
    return SessionResult(index, config.name, wall, simulated, violations, error, exercised, toml)


@dataclass
class CampaignSummary:
    """What a campaign found.

    Attributes:
        seed, sessions, duration, workers: What was asked.
        done: Sessions that ran (fewer if interrupted).
        failed: Sessions with a broken invariant or an error.
        by_invariant: Invariant (or ``"error"``) -> sessions that broke it.
        wall: Wall time of the whole campaign [s].
        session_wall: Sum of the sessions' own wall times [s].
        simulated: Simulated time of all sessions [s].
        exercised: Mean over sessions of each :attr:`SessionResult.exercised` share.
        failures: The failing sessions' names -> their violations, as text.
    """

    seed: int
    sessions: int
    duration: float
    workers: int
    done: int = 0
    failed: int = 0
    by_invariant: dict[str, int] = field(default_factory=dict)
    wall: float = 0.0
    session_wall: float = 0.0
    simulated: float = 0.0
    exercised: dict[str, float] = field(default_factory=dict)
    failures: dict[str, list[str]] = field(default_factory=dict)


def run_campaign(
    sessions: int,
    seed: int,
    workers: int = 1,
    out: Path | None = None,
    duration: float = 3.0,
    limits: Mapping[str, object] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[CampaignSummary, list[SessionResult]]:
    """Run ``sessions`` checked sessions of campaign ``seed`` on ``workers`` processes.

    With ``out``, writes ``summary.csv`` (one row per session), ``summary.json`` (the
    :class:`CampaignSummary`) and, per failing session, ``failures/<name>.toml`` (its run
    configuration: ``mmteleop run`` replays it) and ``failures/<name>.json`` (what broke).
    Ctrl-C stops the campaign; what finished is still written, then KeyboardInterrupt
    propagates.
    """
    t0 = time.perf_counter()
    lim = dict(limits) if limits else None
    results: list[SessionResult] = []
    summary = CampaignSummary(seed, sessions, duration, workers)

    def done(r: SessionResult) -> None:
        results.append(r)
        if progress is not None:
            progress(len(results), sessions)

    try:
        jobs = [(seed, i, duration, lim) for i in range(sessions)]
        run_pool(_run_job, jobs, workers, on_result=lambda job, r: done(r))
    finally:
        results.sort(key=lambda r: r.index)
        _summarise(summary, results, time.perf_counter() - t0)
        if out is not None:
            write_campaign(out, summary, results)
    return summary, results


def _run_job(job: tuple[int, int, float, dict[str, object] | None]) -> SessionResult:
    return run_one(*job)


def _summarise(s: CampaignSummary, results: list[SessionResult], wall: float) -> None:
    s.done, s.wall = len(results), wall
    s.session_wall = sum(r.wall for r in results)
    s.simulated = sum(r.simulated for r in results)
    s.by_invariant = {k: 0 for k in (*CHECKS, "error")}
    for r in results:
        for v in r.violations:
            s.by_invariant[v.invariant] += 1
        s.by_invariant["error"] += bool(r.error)
    s.failed = sum(r.failed for r in results)
    keys = sorted({k for r in results for k in r.exercised})
    s.exercised = {k: float(np.mean([r.exercised.get(k, 0.0) for r in results])) for k in keys}
    s.failures = {
        r.name: [*map(str, r.violations), *([r.error] if r.error else [])] for r in results if r.failed
    }


def write_campaign(out: Path, summary: CampaignSummary, results: list[SessionResult]) -> None:
    """Write ``summary.csv``, ``summary.json`` and the failing sessions into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(asdict(summary), indent=2) + "\n")
    shares = sorted({k for r in results for k in r.exercised})
    with (out / "summary.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "name", "wall_s", "simulated_s", "failed", *CHECKS, "error",
                    *(f"share_{k}" for k in shares)])  # fmt: skip
        for r in results:
            broke = {v.invariant: v.rows for v in r.violations}
            w.writerow([r.index, r.name, f"{r.wall:.4f}", f"{r.simulated:.3f}", int(r.failed),
                        *(broke.get(k, 0) for k in CHECKS), r.error,
                        *(f"{r.exercised.get(k, 0.0):.4f}" for k in shares)])  # fmt: skip
    failed = [r for r in results if r.failed]
    if failed:
        (out / "failures").mkdir(exist_ok=True)
    for r in failed:
        (out / "failures" / f"{r.name}.toml").write_text(r.config_toml)
        detail = {"violations": [asdict(v) for v in r.violations], "error": r.error}
        (out / "failures" / f"{r.name}.json").write_text(json.dumps(detail, indent=2) + "\n")


def summary_table(s: CampaignSummary) -> str:
    """The summary as a few lines of text."""
    lines = [
        f"campaign seed {s.seed}: {s.done} of {s.sessions} sessions of {s.duration:g} s "
        f"({s.simulated:.0f} s simulated) on {s.workers} worker(s) in {s.wall:.1f} s "
        f"({s.session_wall / max(s.done, 1) * 1e3:.0f} ms per session)",
        f"failed sessions: {s.failed}",
    ]
    lines += [f"  {k:<22} {n}" for k, n in s.by_invariant.items()]
    shares = ", ".join(f"{k} {v:.3f}" for k, v in s.exercised.items())
    lines.append(f"exercised (mean share of rows): {shares}")
    return "\n".join(lines)
