"""Per-step time of the slave controller: thesis, smooth, literal reference, (pink).

Run: ``PYTHONPATH=src python benchmarks/bench_slave.py [--steps N] [--behaviour]``.

Every method steps through the same recorded closed-loop trajectory (stretch forward
with a roll about the flange joint, base released and fixed several times, a joint in
its limit zone), so each step sees a realistic mix of fixed- and moving-base cases.
Times are of ``step`` alone (input checks, kinematics, solve, limits, the returned
command), measured one call at a time with perf_counter_ns.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mmteleop.control.slave import SlaveConfig, SlaveController
from mmteleop.kinematics import MobileManipulator

sys.path.insert(0, str(Path(__file__).resolve().parent))
from thesis_reference_slave import ThesisReference  # noqa: E402

MM = MobileManipulator.default()


def trajectory(n: int, dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """States and twists of a closed loop of the smooth controller (n steps)."""
    ctrl = SlaveController(SlaveConfig())
    q = MM.q_home.copy()
    qs, tws = np.empty((n, 10)), np.empty((n, 6))
    for k in range(n):
        F = MM.frames(q)
        R, axis = F[-1][:3, :3], F[-2][:3, 2]
        tw = np.r_[R.T @ np.array([0.1, 0.0, 0.0]), R.T @ (0.2 * axis)]
        qs[k], tws[k] = q, tw
        q = q + MM.M(q) @ ctrl.step(q, tw, dt).u * dt
    return qs, tws


def time_calls(fn, qs: np.ndarray, tws: np.ndarray, repeat: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    out = np.empty(repeat * len(qs))
    i = 0
    clock = time.perf_counter_ns
    for _ in range(repeat):
        for q, tw in zip(qs, tws, strict=True):
            t0 = clock()
            fn(q, tw)
            out[i] = clock() - t0
            i += 1
    return out / 1000.0  # [us]


def pink_stepper():  # type: ignore[no-untyped-def]
    """The same fixed-base end-effector + limits problem in pink, if installed."""
    try:
        import pink  # noqa: F401
        import pinocchio as pin
        from pink import solve_ik
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask
    except ImportError:
        return None
    m = MM.model
    model = pin.Model()
    T0 = MM.frames(np.zeros(10))[3]  # base frame (x = y = phi = 0): the arm is fixed
    parent, placement = 0, pin.SE3(T0[:3, :3], T0[:3, 3])
    for k, r in enumerate(m.dh[4:]):
        placement = placement * pin.SE3(pin.utils.rotate("z", r.theta), np.zeros(3))
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"arm_{k + 1}")
        model.lowerPositionLimit[k] = m.arm.position_lower[k]
        model.upperPositionLimit[k] = m.arm.position_upper[k]
        model.velocityLimit[k] = m.arm.velocity_limit[k]
        model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
        fixed = pin.SE3(np.eye(3), np.array([0, 0, r.d])) * pin.SE3(np.eye(3), np.array([r.a, 0, 0]))
        placement = fixed * pin.SE3(pin.utils.rotate("x", r.alpha), np.zeros(3))
        parent = jid
    model.addFrame(pin.Frame("flange", parent, placement, pin.FrameType.OP_FRAME))
    data = model.createData()
    task = FrameTask("flange", position_cost=1.0, orientation_cost=1.0)
    limits = [ConfigurationLimit(model), VelocityLimit(model)]
    dt = 0.01
    import qpsolvers

    solver = "daqp" if "daqp" in qpsolvers.available_solvers else qpsolvers.available_solvers[0]

    def step(q: np.ndarray, tw: np.ndarray) -> np.ndarray:
        conf = pink.Configuration(model, data, q[3:].copy())
        T = conf.get_transform_frame_to_world("flange")
        task.set_target(T * pin.exp6(pin.Motion(tw[:3] * dt, tw[3:] * dt)))
        return solve_ik(conf, [task], dt, solver=solver, limits=limits)

    # consistency: pink's model must be ours
    q = MM.q_home
    conf = pink.Configuration(model, data, q[3:].copy())
    Tp = conf.get_transform_frame_to_world("flange").homogeneous
    if not np.allclose(Tp, MM.fk(q), atol=1e-9):
        raise RuntimeError("pink model does not reproduce the DH forward kinematics")
    return step, solver


def behaviour(limit_acceleration: bool, T: float = 20.0, dt: float = 0.01) -> None:
    """The closed-loop numbers of docs/slave.md: thesis against smooth, same input."""
    print(f"\nstretch 0.1 m/s + roll 0.2 rad/s, {T:.0f} s at {1 / dt:.0f} Hz, "
          f"limit_acceleration={limit_acceleration}")  # fmt: skip
    print(f"{'':10s} {'release s':>9s} {'min P_a/dl':>10s} {'end P_a/dl':>10s} {'switches':>8s} "
          f"{'set chg':>7s} {'max |Jbar u - xi|':>17s} {'min margin rad':>14s}")  # fmt: skip
    for method in ("thesis", "smooth"):
        cfg = SlaveConfig(method=method, limit_acceleration=limit_acceleration)
        ctrl = SlaveController(cfg)
        q = MM.q_home.copy()
        pa, mov, res, margin, changes, prev = [], [], [], np.inf, 0, ()
        for _ in range(int(T / dt)):
            F = MM.frames(q)
            R, axis = F[-1][:3, :3], F[-2][:3, 2]
            cmd = ctrl.step(q, np.r_[R.T @ np.array([0.1, 0, 0]), R.T @ (0.2 * axis)], dt)
            pa.append(cmd.manipulability)
            mov.append(cmd.base_moving)
            res.append(cmd.diagnostics["residual"])
            changes += cmd.active_limits != prev
            prev = cmd.active_limits
            q = q + MM.M(q) @ cmd.u * dt
            margin = min(margin, np.min(MM.q_upper[3:] - q[3:]), np.min(q[3:] - MM.q_lower[3:]))
        pa_a, mov_a = np.array(pa), np.array(mov)
        first = int(np.argmax(mov_a))
        print(f"{method:10s} {first * dt:9.2f} {pa_a[first:].min() / cfg.delta_l:10.3f} "
              f"{pa_a[-1] / cfg.delta_l:10.3f} {int(np.sum(np.diff(mov_a.astype(int)) != 0)):8d} "
              f"{changes:7d} {max(res):17.2e} {margin:14.3f}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=2000, help="trajectory length")
    ap.add_argument("--repeat", type=int, default=5, help="passes over it per method")
    ap.add_argument("--behaviour", action="store_true", help="also print the closed-loop table")
    args = ap.parse_args()
    qs, tws = trajectory(args.steps)
    rows = {}
    for method in ("thesis", "smooth"):
        ctrl = SlaveController(SlaveConfig(method=method))

        def fn(q, tw, c=ctrl):  # type: ignore[no-untyped-def]
            return c.step(q, tw, 0.01)

        time_calls(fn, qs[:200], tws[:200], 1)  # warm up (compiled code is cached)
        rows[f"method={method!r}"] = time_calls(fn, qs, tws, args.repeat)
    cfg = SlaveConfig(method="thesis")
    ref = ThesisReference(
        delta_l=cfg.delta_l, delta_h=cfg.delta_h, c_alpha=cfg.c_alpha, kappa1=cfg.kappa1,
        kappa2=cfg.kappa2, epsilon=cfg.epsilon, delta=cfg.delta,
        singular_pa=cfg.thesis_singular_pa, singular_angle=cfg.thesis_singular_angle,
        singular_speed=cfg.thesis_singular_speed,
    )  # fmt: skip
    n_ref = min(args.steps, 1000)
    rows["literal reference (numpy, eps=0.1)"] = time_calls(
        lambda q, tw: ref.step(q, tw), qs[:n_ref], tws[:n_ref], 1
    )
    pk = pink_stepper()
    if pk is not None:
        step, solver = pk
        time_calls(step, qs[:50], tws[:50], 1)
        rows[f"pink solve_ik (arm only, {solver})"] = time_calls(step, qs[:n_ref], tws[:n_ref], 1)
    base = np.median(rows["method='smooth'"])
    print(f"{'':38s} {'median us':>10s} {'p99 us':>10s} {'median / smooth':>16s}")
    for name, t in rows.items():
        med, p99 = np.median(t), np.percentile(t, 99)
        print(f"{name:38s} {med:10.1f} {p99:10.1f} {med / base:16.2f}")
    if pk is None:
        print("(pink not installed: pip install pin-pink daqp to add its row)")
    if args.behaviour:
        behaviour(False)
        behaviour(True)


if __name__ == "__main__":
    main()
