"""Timing of the live two-process link: loop rates, and how fast the slave stops a dead master.

The figures tests/test_live.py used to assert as bounds (a 1 kHz rate above 900 Hz, the
watchdog's stop within its timeout + 20 ms, the last command just before the kill) are
measured here and printed; the tests judge the same runs by state (counts, sequence
numbers, the slave's own log), which no load can change.

Four parts; the first three with real ``python -m mmteleop slave`` / ``master`` processes on a free
loopback port (default RunConfig: 1 kHz both sides, 100 ms watchdog):

- ``rates``: master and slave for ``--duration`` s: each loop's ticks, skipped deadlines,
  rate, overruns, worst lateness; feedback the master accepted per master tick.
- ``kill``: a master drives for ``--drive`` s and is killed (SIGKILL); from the slave's log
  (its clock, placed on this process' monotonic clock by ``clock_epoch_monotonic``): when
  the last command arrived relative to the kill, when the watchdog held relative to that
  command (the timeout is 100 ms; the rest is the slave's tick spacing), and when the
  commanded u was zero relative to the kill.
- ``page``: master ``--device web`` + slave, and a real headless Chromium (Playwright)
  that opens the page, holds the clutch key and drags the handle up and down for
  ``--page-duration`` s (the page re-rendering all along; ``--browser-nice`` lowers the
  browser's priority): both loops' skipped deadlines
  and overruns, tick (body) times p50/p99/max, and the slave's watchdog holds while
  the master drove (spurious: the master never stopped sending), from the slave's log.
  With ``--realtime`` every master and slave runs with ``--realtime`` (``--cpus M,S``
  pins their loops) and the page part also prints what each loop thread went through
  (policy read back, involuntary switches, page faults, GC collections); with
  ``--low-latency`` both use Zenoh's low-latency transport. It also prints the ticks
  over 2 ms: whether the loop thread was off the CPU meanwhile, and whether the two
  loops stalled at once. ``--logs DIR`` keeps the two processes' consoles.
- ``timer``: the machine's own floor: a bare thread (SCHED_FIFO 90 with ``--realtime``)
  sleeps 0.5 ms over and over for ``--timer-duration`` s, nothing else running, and the
  bench prints how often and how late it woke. A loop that sleeps between ticks cannot
  do better than this; on this 2-vCPU virtual machine it woke up to 8 ms late about once
  a second (docs/live.md, "What the machine allows").
- ``hook``: the web page's per-tick hook as the master's tick calls it, 3300 times (a
  redraw every 33rd): its time on all ticks and on the redraw ticks, independent of the
  machine's other load (run it with an older ``src`` on ``PYTHONPATH`` to compare).

Run: ``./py benchmarks/bench_live.py [--duration 10] [--drive 1.0] [--repeat 3]
[--page-duration 60] [--browser-nice 0] [--parts rates,kill,page,timer,hook] [--realtime]
[--low-latency] [--cpus M,S] [--logs DIR] [--timer-duration 30]``
(figures depend on the machine and its load: say which when you quote them).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WATCHDOG_TIMEOUT = 0.1  # RunConfig's default [s]
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
#: Flags every master / slave process gets (``--realtime``, ``--cpus``; set by main).
LOOP_ARGS: dict[str, list[str]] = {"master": [], "slave": []}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(role: str, endpoint: str, robot: str, *args: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "mmteleop", role, "--endpoint", endpoint, "--robot", robot, *args]
    argv += LOOP_ARGS[role]
    return subprocess.Popen(argv, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_file(path: Path, proc: subprocess.Popen[str], timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None or time.monotonic() > end:
            raise RuntimeError(f"{path.name} not written: {proc.communicate()[1]}")
        time.sleep(0.02)


def _stop(proc: subprocess.Popen[str]) -> str:
    proc.send_signal(signal.SIGINT)
    return proc.communicate(timeout=30)[1]


def rates(duration: float) -> None:
    """Both loops for ``duration`` s; print their counts and rates."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ep, robot = f"tcp/127.0.0.1:{_free_port()}", f"bench{os.getpid()}"
        slave = _start("slave", ep, robot, "--stats", str(tmp / "s.json"), "--ready-file", str(tmp / "s.rdy"))
        try:
            _wait_file(tmp / "s.rdy", slave)
            master = _start(
                "master", ep, robot, "--device", "scripted", "--duration", str(duration),
                "--stats", str(tmp / "m.json"),
            )  # fmt: skip
            master.communicate(timeout=duration + 120)
        finally:
            _stop(slave)
        m = json.loads((tmp / "m.json").read_text())
        s = json.loads((tmp / "s.json").read_text())
    for name, lp in (("master", m["loop"]), ("slave", s["loop"])):
        print(
            f"  {name:6s} ticks {lp['ticks']:6d}  skipped {lp['skipped']:5d}  rate {lp['rate']:7.1f} Hz  "
            f"overruns {lp['overruns']:5d}  worst lateness {1000 * lp['worst_lateness']:7.2f} ms"
        )
    fb = m["feedback"]
    print(
        f"  feedback accepted per master tick {fb['accepted'] / max(m['loop']['ticks'], 1):.3f}  "
        f"(missing {fb['missing']}); commands accepted {s['commands']['accepted']} of "
        f"{m['commands']['sent']} sent"
    )


def kill(drive: float) -> tuple[float, float, float] | None:
    """Kill a driving master; return (arrival of the last command applied before the
    kill, the hold after that arrival, zero u after the kill) [ms], from the slave's log."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ep, robot = f"tcp/127.0.0.1:{_free_port()}", f"bench{os.getpid()}"
        slave = _start(
            "slave", ep, robot, "--log", str(tmp / "s.npz"), "--stats", str(tmp / "s.json"),
            "--ready-file", str(tmp / "s.rdy"),
        )  # fmt: skip
        try:
            _wait_file(tmp / "s.rdy", slave)
            alice = _start("master", ep, robot, "--device", "scripted", "--ready-file", str(tmp / "a.rdy"))
            _wait_file(tmp / "a.rdy", alice)
            time.sleep(drive)  # let her drive
            alice.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            alice.communicate(timeout=10)
            time.sleep(0.5)  # the hold, logged
        finally:
            _stop(slave)
        log = dict(np.load(tmp / "s.npz"))
    t, seq, wd, u = log["t"], log["seq"], log["watchdog"], log["u_cmd"]
    t_kill_slave = t_kill - float(log["clock_epoch_monotonic"])
    applied = np.nonzero((seq >= 0) & (wd == 0))[0]
    if applied.size == 0:
        return None  # every command arrived too old (a stalled machine): nothing to time
    last_ok = applied[-1]  # the last tick that applied a command
    first_new = int(np.argmax(seq == seq[last_ok]))  # that command's arrival
    first_hold = last_ok + 1
    speed = np.linalg.norm(u, axis=1)
    zero = np.nonzero((t > t_kill_slave) & (speed == 0.0))[0][0]
    return (
        1000 * (t_kill_slave - t[first_new]),
        1000 * (t[first_hold] - t[first_new]),
        1000 * (t[zero] - t_kill_slave),
    )


CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]


def _drag_page(url: str, anchor: np.ndarray, duration: float) -> int:
    """Open ``url`` in headless Chromium, hold key C and drag the handle's z arrow up and
    down until ``duration`` s have passed; returns the number of drags."""
    from playwright.sync_api import sync_playwright

    try:
        from mmteleop.web.device import HANDLE_SCALE
    except ImportError:  # the page before the handle grew
        HANDLE_SCALE = 0.3
    grab = 0.9 * HANDLE_SCALE  # along the z arrow, clear of the rotation rings

    # camera from the robot's right (URL parameters override the page's own camera)
    look = anchor + [0.3, 0.0, 0.0]
    cam = look + [0.0, -2.2, 0.1]
    fov = np.deg2rad(75.0)  # viser's default (its URL has no fov; the page keeps it)
    q = "&".join(
        f"{k}={','.join(f'{v:.4f}' for v in x)}"
        for k, x in (
            ("initialCameraPosition", cam),
            ("initialCameraLookAt", look),
            ("initialCameraUp", (0, 0, 1)),
        )
    )
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 800, "height": 500})
        page.goto(f"{url}/?{q}")
        page.wait_for_selector("canvas", state="attached", timeout=120_000)
        time.sleep(2.0)
        box = page.evaluate("""() => { let b = null; for (const c of document.querySelectorAll('canvas')) {
            const r = c.getBoundingClientRect(); if (!b || r.width * r.height > b.w * b.h)
            b = {x: r.x, y: r.y, w: r.width, h: r.height}; } return b; }""")

        def px(x: np.ndarray) -> np.ndarray:
            f = (look - cam) / np.linalg.norm(look - cam)
            r = np.cross(f, [0.0, 0.0, 1.0])
            r /= np.linalg.norm(r)
            u = np.cross(r, f)
            d = x - cam
            t = np.tan(fov / 2)
            W, H = box["w"], box["h"]
            return np.array(
                [
                    box["x"] + (d @ r / (d @ f * t * W / H) + 1) / 2 * W,
                    box["y"] + (1 - d @ u / (d @ f * t)) / 2 * H,
                ]
            )

        page.mouse.move(box["w"] * 0.2, box["h"] * 0.9)
        page.keyboard.down("c")
        drags, z, end = 0, 0.0, time.monotonic() + duration
        while time.monotonic() < end:
            dz = 0.15 if drags % 2 == 0 else -0.15
            a = px(anchor + [0.0, 0.0, grab + z])
            b = px(anchor + [0.0, 0.0, grab + z + dz])
            page.mouse.move(*a)
            time.sleep(0.2)
            page.mouse.down()
            for s in np.linspace(0, 1, 6)[1:]:
                page.mouse.move(*(a + (b - a) * s))
                time.sleep(0.05)
            page.mouse.up()
            z += dz
            drags += 1
        page.keyboard.up("c")
        time.sleep(0.5)
        browser.close()
    return drags


def page(duration: float, browser_nice: int, logs: str = "") -> None:
    """Master with the web page + slave; Chromium drags the handle for ``duration`` s.

    The browser (and its driver) may run ``browser_nice`` lower in priority than the
    loops (0: as in the issue, the page open on the loops' machine). ``logs``: a folder
    for the processes' stderr.
    """
    from mmteleop.kinematics import MobileManipulator
    from mmteleop.model import load_robot

    robot = MobileManipulator(load_robot())
    anchor = robot.fk(robot.q_home, "ee")[:3, 3]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ep, robot_name, port = f"tcp/127.0.0.1:{_free_port()}", f"bench{os.getpid()}", _free_port()
        slave = _start(
            "slave", ep, robot_name, "--log", str(tmp / "s.npz"), "--stats", str(tmp / "s.json"),
            "--ready-file", str(tmp / "s.rdy"),
        )  # fmt: skip
        try:
            _wait_file(tmp / "s.rdy", slave)
            master = _start(
                "master", ep, robot_name, "--device", "web", "--web-port", str(port),
                "--stats", str(tmp / "m.json"), "--ready-file", str(tmp / "m.rdy"),
            )  # fmt: skip
            try:
                _wait_file(tmp / "m.rdy", master)
                os.nice(browser_nice)  # the browser and its driver start after this
                drags = _drag_page(f"http://127.0.0.1:{port}", anchor, duration)
            finally:
                m_err = _stop(master)
        finally:
            s_err = _stop(slave)
        if logs:  # the processes' consoles, for a closer look
            Path(logs).mkdir(parents=True, exist_ok=True)
            (Path(logs) / "master.log").write_text(m_err)
            (Path(logs) / "slave.log").write_text(s_err)
        m = json.loads((tmp / "m.json").read_text())
        s = json.loads((tmp / "s.json").read_text())
        log = dict(np.load(tmp / "s.npz"))
    for name, lp in (("master", m["loop"]), ("slave", s["loop"])):
        missed = lp["skipped"] / max(lp["skipped"] + lp["ticks"], 1)
        print(
            f"  {name:6s} ticks {lp['ticks']:6d}  skipped {lp['skipped']:5d} ({100 * missed:.2f} %)  "
            f"overruns {lp['overruns']:5d}  tick p50 {1e3 * lp['body_median']:.3f} ms  "
            f"p99 {1e3 * lp['body_p99']:.3f} ms  max {1e3 * lp['body_max']:.1f} ms"
        )
    _slow_ticks(m["loop"], s["loop"])
    for name, r in (("master", m["loop_thread"]), ("slave", s["loop_thread"])):
        print(
            f"  {name:6s} loop thread {r['policy']} {r['priority']} on CPUs {r['cpus']}: "
            f"involuntary switches {r['involuntary_switches']}, page faults {r['minor_faults']}, "
            f"GC collections {r['gc_collections']}"
        )
    wd, seq = log["watchdog"], log["seq"]
    applied = np.nonzero((seq >= 0) & (wd == 0))[0]
    if applied.size:
        span = wd[applied[0] : applied[-1] + 1] > 0.5
        starts = int(np.sum(np.diff(span.astype(int)) > 0))
        ee = log["ee_pos"][applied[0] : applied[-1] + 1]
        path = float(np.sum(np.linalg.norm(np.diff(ee, axis=0), axis=1)))
        print(
            f"  {drags} drags; the slave held {starts} times ({int(span.sum())} ticks) while the "
            f"master drove; ee path {path:.2f} m; master clutch ticks {m['clutch_ticks']}"
        )
    else:
        print("  the slave applied no command: no drive to judge")


def _slow_ticks(m: dict, s: dict) -> None:
    """Ticks over 2 ms: on or off the CPU, and whether both loops stalled at once."""
    spans = {}
    for name, lp in (("master", m), ("slave", s)):
        slow = lp.get("slow", [])
        off = sum(1 for x in slow if x["cpu"] < 0.5 * x["wall"])
        spans[name] = [(x["start"], x["start"] + x["wall"]) for x in slow]
        worst = sorted(slow, key=lambda x: -x["wall"])[:3]
        print(
            f"  {name:6s} ticks over 2 ms: {lp.get('slow_ticks', 0)} ({off} of {len(slow)} kept "
            "mostly off the CPU); longest (wall/CPU ms): "
            + ", ".join(f"{1e3 * x['wall']:.1f}/{1e3 * x['cpu']:.1f}" for x in worst)
        )
    both = sum(1 for a, b in spans["master"] if any(c < b and a < d for c, d in spans["slave"]))
    print(f"  master slow ticks overlapping a slave slow tick: {both} of {len(spans['master'])}")


def timer(duration: float, realtime: bool) -> None:
    """A bare thread sleeping 0.5 ms over and over: how late the machine wakes it."""
    if realtime:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(90))
    late = []
    n = 0
    end = time.perf_counter() + duration
    try:
        while (t := time.perf_counter()) < end:
            time.sleep(0.0005)
            late.append(time.perf_counter() - t - 0.0005)
            n += 1
    finally:
        if realtime:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    a = np.sort(np.asarray(late))
    print(
        f"  {n} sleeps of 0.5 ms ({'SCHED_FIFO 90' if realtime else 'SCHED_OTHER'}): woke late by "
        f"p50 {1e3 * a[n // 2]:.3f} ms, p99 {1e3 * a[int(0.99 * n)]:.3f} ms, max {1e3 * a[-1]:.1f} ms; "
        f"{int(np.sum(a > 0.001))} over 1 ms, {int(np.sum(a > 0.005))} over 5 ms"
    )


def hook(n: int = 3300) -> None:
    """Time the page's hook inside a master tick (``WebPage`` before the page process)."""
    from mmteleop.channel.message import Delivery, Message
    from mmteleop.control.master import MasterController
    from mmteleop.control.messages import SlaveFeedback
    from mmteleop.kinematics import MobileManipulator
    from mmteleop.runtime.config import run_config_from_dict

    cfg = run_config_from_dict({"master": {"frame": "world"}})
    mm = MobileManipulator.default()
    fb = SlaveFeedback(q=mm.q_home, T_world_ee=mm.fk(mm.q_home, "ee"), base_moving=False, manipulability=0.02)
    delivery = Delivery(Message(seq=0, t_send=0.0, payload=fb), age=0.0)
    proc = type("Proc", (), {"period": 0.001, "master": MasterController(cfg.master), "prediction": None})()
    try:
        from mmteleop.web.process import PageProcess

        page: object = PageProcess(cfg, port=_free_port())
        name, device = "PageProcess.on_tick (page process)", page
    except ImportError:  # before the page process: viser and the drawing in this process
        from mmteleop.web.page import WebPage

        page = WebPage(cfg, port=_free_port())
        name, device = "WebPage.on_tick (in-process page)", page.device  # type: ignore[attr-defined]
    try:
        out = proc.master.step(0.0, device.read(0.0), delivery)  # type: ignore[attr-defined]
        dt = np.zeros(n)
        for k in range(n):
            t0 = time.perf_counter()
            page.on_tick(k, k * 0.001, delivery, out, proc)  # type: ignore[attr-defined]
            dt[k] = time.perf_counter() - t0
    finally:
        device.close()  # type: ignore[attr-defined]
    redraw = dt[::33]
    print(
        f"  {name}: all ticks p50 {1e6 * np.median(dt):.1f} us, p99 {1e6 * np.percentile(dt, 99):.0f} us; "
        f"redraw ticks median {1e3 * np.median(redraw):.3f} ms, max {1e3 * redraw.max():.2f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="length of the rates run [s]")
    ap.add_argument("--drive", type=float, default=1.0, help="time the killed master drives [s]")
    ap.add_argument("--repeat", type=int, default=3, help="kills to time")
    ap.add_argument("--page-duration", type=float, default=60.0, help="length of the page's drags [s]")
    ap.add_argument("--browser-nice", type=int, default=0, help="niceness added for the browser")
    ap.add_argument("--parts", default="rates,kill,page,timer,hook", help="parts to run (comma-separated)")
    ap.add_argument("--realtime", action="store_true", help="run both loops with --realtime")
    ap.add_argument("--low-latency", action="store_true", help="both loops on Zenoh's low-latency transport")
    ap.add_argument("--timer-duration", type=float, default=30.0, help="length of the timer part [s]")
    ap.add_argument("--cpus", default="", metavar="M,S", help="pin the master, slave loops to these CPUs")
    ap.add_argument("--logs", default="", metavar="DIR", help="write the page part's consoles here")
    args = ap.parse_args()
    if args.realtime:
        for role in LOOP_ARGS:
            LOOP_ARGS[role].append("--realtime")
    if args.low_latency:
        for role in LOOP_ARGS:
            LOOP_ARGS[role].append("--low-latency")
    if args.cpus:
        for role, cpu in zip(("master", "slave"), args.cpus.split(","), strict=True):
            LOOP_ARGS[role] += ["--cpu", cpu]
    parts = set(args.parts.split(","))
    if "rates" in parts:
        print(f"rates: scripted master and slave for {args.duration:g} s at 1 kHz")
        rates(args.duration)
    if "kill" in parts:
        print(f"kill: a master driving {args.drive:g} s is SIGKILLed ({args.repeat} times) [ms]")
        print(f"  {'last cmd before kill':>22s} {'hold after its arrival':>22s} {'zero u after kill':>18s}")
        for _ in range(args.repeat):
            r = kill(args.drive)
            if r is None:
                print("  the slave applied none of the master's commands (all too old): not timed")
            else:
                print(f"  {r[0]:22.1f} {r[1]:22.1f} {r[2]:18.1f}")
        print(f"  (watchdog timeout {1000 * WATCHDOG_TIMEOUT:.0f} ms)")
    if "page" in parts:
        print(f"page: web master + slave, Chromium dragging the handle for {args.page_duration:g} s")
        page(args.page_duration, args.browser_nice, args.logs)
    if "timer" in parts:
        print(f"timer: a bare thread sleeping 0.5 ms over and over for {args.timer_duration:g} s")
        timer(args.timer_duration, args.realtime)
    if "hook" in parts:
        print("hook: the web page's per-tick hook inside a 1 kHz master tick (3300 ticks)")
        hook()


if __name__ == "__main__":
    main()
