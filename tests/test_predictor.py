"""The predictive display's shadow of the slave (``master.predict_period``).

Oracle: the true end-effector position the recorder logs (``ee_pos``, MuJoCo plant),
time-aligned: the prediction *now* against the truth at the same time, the prediction
*at arrival* against the truth one forward delay later; and the delayed view the master
has without it.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import largest_canvas

from mmteleop.control import predictor as PD
from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

PREDICT = ["master.predict_period=0.01"]


def _run(case: str, *extra: str) -> tuple[Session, dict[str, np.ndarray]]:
    s = Session(run_config_from_dict(case_tables(case), [*PREDICT, *extra]))
    return s, s.run().arrays()


def _delayed_view(d: dict[str, np.ndarray]) -> np.ndarray:
    """The ee position the master sees: the truth at t - bwd_age."""
    t = d["t"]
    return np.stack([np.interp(t - d["bwd_age"], t, d["ee_pos"][:, j]) for j in range(3)], axis=1)


@pytest.mark.parametrize("case", ["case2", "case3", "case5", "case6"])
def test_the_prediction_now_is_within_a_tenth_of_the_motion(case: str) -> None:
    s, d = _run(case)
    ee, pred = d["ee_pos"], d["pred_ee_now"]
    assert np.isfinite(pred).all()
    amplitude = np.linalg.norm(ee - ee[0], axis=1).max()
    err = np.linalg.norm(pred - ee, axis=1)
    assert err.max() <= 0.1 * amplitude, (err.max(), amplitude)
    # ... and far closer than what the master sees without it (a 1 s old robot)
    late = d["t"] > 1.5
    seen = np.linalg.norm(_delayed_view(d)[late] - ee[late], axis=1)
    assert err[late].max() < 0.1 * seen.max(), (err.max(), seen.max())
    # the ghost's configuration puts the ee where the prediction does
    q, p_now, _ = s.prediction  # type: ignore[misc]
    np.testing.assert_allclose(s.robot.fk(q, "ee")[:3, 3], p_now, atol=0.02)


def test_at_arrival_is_where_the_robot_is_one_forward_delay_later() -> None:
    """Both paths delayed 0.5 s: the command sent now moves the robot from t + 0.5 s on."""
    _, d = _run("case2", "link.mode=both", "link.channel.delay=0.5")
    t, ee = d["t"], d["ee_pos"]
    fwd = 0.5
    ahead = t < t[-1] - fwd
    truth = np.stack([np.interp(t[ahead] + fwd, t, ee[:, j]) for j in range(3)], axis=1)
    amplitude = np.linalg.norm(ee - ee[0], axis=1).max()
    err_arrival = np.linalg.norm(d["pred_ee_arrival"][ahead] - truth, axis=1)
    err_now = np.linalg.norm(d["pred_ee_now"] - ee, axis=1)
    assert err_arrival.max() <= 0.1 * amplitude, (err_arrival.max(), amplitude)
    assert err_now.max() <= 0.1 * amplitude, (err_now.max(), amplitude)
    # the two differ by the motion in between, which the arrival prediction has
    moving = (t[ahead] > 3.0) & (t[ahead] < 10.0)
    gap = np.linalg.norm(truth[moving] - ee[ahead][moving], axis=1)
    assert err_arrival[moving].max() < 0.2 * gap.max(), (err_arrival[moving].max(), gap.max())


def test_off_by_default_and_one_model_step_per_period() -> None:
    cfg = run_config_from_dict(case_tables("case2"), ["plant.kind=kinematic", "duration=2"])
    s = Session(cfg)
    d = s.run().arrays()
    assert np.isnan(d["pred_ee_now"]).all() and s.prediction is None
    s = Session(run_config_from_dict(case_tables("case2"), ["plant.kind=kinematic", "duration=2",
                                                             "master.predict_period=0.02"]))  # fmt: skip
    s.run()
    pr = s.predictor
    # 2 s at 20 ms: 100 steps after the start entry (the ring holds the last 2 s + ...)
    assert pr.f[PD.F_NEXT] == pytest.approx(2.0, abs=1e-9)
    assert pr.ring_t[pr.i[PD.I_HEAD]] == pytest.approx(2.0, abs=1e-9)
    assert np.all(np.diff(np.sort(pr.ring_t[: pr.i[PD.I_COUNT]])) == pytest.approx(0.02))


def test_the_page_draws_the_ghost_ahead_of_the_delayed_robot() -> None:
    """Real Chromium drives the page of a 1 s-delay session: while the robot moves, the
    ghost's ee is where the true robot is (not where the delayed view shows it); at rest
    the two coincide. The screenshot of the moving ghost is kept as web_ghost.png."""
    import os
    import shutil
    import threading
    import time

    from test_web import ARTIFACTS, CHROMIUM, CHROMIUM_ARGS, _drag, _project, _wait, free_port

    if not os.path.exists(CHROMIUM) or shutil.which(CHROMIUM) is None:
        pytest.skip(f"no browser at {CHROMIUM}: apt-get install chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright missing: pip install playwright")
    pytest.importorskip("viser")
    from mmteleop.web.live_demo import LiveDemo

    master = {"frame": "world", "predict_period": 0.02, "gain_schedule": "delay"}
    cfg = run_config_from_dict({"master": master,
                                "link": {"channel": {"delay": 1.0}},
                                "rates": {"slave_period": 0.005, "log_period": 0.01}})  # fmt: skip
    demo = LiveDemo(cfg, port=free_port())
    dev, view = demo.device, demo.view
    anchor = dev.anchor.copy()  # the camera of test_web's drags
    look_at = anchor + np.array([0.3, 0.0, 0.0])
    cam_pos, fov = look_at + np.array([0.0, -2.2, 0.1]), np.deg2rad(50)
    cam = dev.server.initial_camera
    cam.position, cam.look_at, cam.up, cam.fov = cam_pos, look_at, (0.0, 0.0, 1.0), fov
    threading.Thread(target=demo.run, daemon=True).start()
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / ".gitignore").write_text("*\n")

    def gap() -> float:  # ghost ee (now) vs the delayed ee the view draws
        return float(np.linalg.norm(np.subtract(view.ghost.now.position, view.measured.position)))

    def truth_error() -> float:  # ghost ee vs the simulated robot's true ee, same instant
        s = demo.session
        pred = s.prediction
        if pred is None:
            return float("inf")
        return float(np.linalg.norm(pred[1] - s.robot.fk(s.loop.q, "ee")[:3, 3]))

    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            page = browser.new_page(viewport={"width": 960, "height": 600})
            page.goto(f"http://127.0.0.1:{demo.port}/")
            page.wait_for_selector("canvas", state="attached", timeout=30_000)
            assert _wait(lambda: bool(dev.server.get_clients()), 60.0), "the page never connected"
            assert _wait(lambda: view.ghost.visible, 300.0), "no ghost drawn"
            box = largest_canvas(page)

            def px(x: np.ndarray) -> np.ndarray:
                return _project(x, cam_pos, look_at, fov, box["width"], box["height"]) + [box["x"], box["y"]]

            page.mouse.move(box["width"] * 0.2, box["height"] * 0.9)
            page.keyboard.down("c")
            assert _wait(lambda: dev.clutch_held, 30.0), "key C did not hold the clutch"
            start = anchor + [0.0, 0.0, 0.27]
            worst = [0.0, float("inf")]  # the largest gap seen, the truth error then
            sampling = threading.Event()

            def sample() -> None:
                while not sampling.wait(0.01):
                    g, e = gap(), truth_error()
                    if g > worst[0]:
                        worst[:] = [g, e]

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            _drag(page, px(start), px(start + [0.0, 0.0, 0.15]), shot=ARTIFACTS / "web_ghost_drag.png")
            time.sleep(3.0)  # the robot follows over 1 / k3 ~ 1.6 s
            sampling.set()
            sampler.join()
            # moving: the ghost ran ahead of the delayed robot and sat on the true one
            assert worst[0] > 0.02, f"the ghost never left the delayed robot ({worst})"
            # (read from another thread while the loop runs: up to a log period apart)
            assert worst[1] < 0.25 * worst[0], worst
            ee = demo.session.robot.fk(demo.session.loop.q, "ee")[:3, 3]
            for client in dev.server.get_clients().values():  # turn to the robot
                client.camera.look_at = ee
                client.camera.position = ee + np.array([0.4, -2.4, 0.8])
            time.sleep(0.5)
            page.screenshot(path=str(ARTIFACTS / "web_ghost.png"))
            # at rest the delayed view catches up with the ghost
            assert _wait(lambda: gap() < 0.005, 60.0), f"the ghost and the robot never met ({gap()})"
            page.keyboard.up("c")
            browser.close()
    finally:
        demo.stop()


def test_the_figures_draw_what_the_log_holds() -> None:
    from mmteleop.viz.figures import delay_step_figure, prediction_figure

    t = np.arange(0.0, 10.0, 0.01)
    ee = np.stack([0.1 * t, np.zeros_like(t), np.full_like(t, 0.5)], axis=1)  # 0.1 m/s along x
    d = {"t": t, "ee_pos": ee, "pred_ee_now": ee + 1e-3, "bwd_age": np.full_like(t, 1.0)}
    fig = prediction_figure(d, "synthetic")
    x = fig.axes[0]
    true, seen, pred = x.get_lines()[:3]
    np.testing.assert_allclose(pred.get_ydata(), ee[:, 0] + 1e-3)
    late = t >= 1.0  # the delayed view is the truth 1 s ago: 0.1 m behind
    np.testing.assert_allclose(seen.get_ydata()[late], 0.1 * (t[late] - 1.0), atol=1e-12)
    dist_seen, dist_pred = fig.axes[3].get_lines()
    np.testing.assert_allclose(dist_seen.get_ydata()[late], 0.1, atol=1e-12)
    np.testing.assert_allclose(dist_pred.get_ydata(), np.sqrt(3) * 1e-3, rtol=1e-9)
    e = np.stack([0.1 + 0 * t, 0 * t, 0 * t], axis=1)  # (4.13) with k3 = 0.7
    run = {"t": t, "error": e, "twist_master": np.concatenate([-0.7 * e, 0 * e], axis=1), "bwd_age": 0 * t}
    fig = delay_step_figure({"a": run})
    np.testing.assert_allclose(fig.axes[2].get_lines()[0].get_ydata(), 0.7, rtol=1e-12)
