"""``mmteleop slave``, ``mmteleop master``, ``mmteleop teleop``: the live loop over Zenoh.

- ``slave``: plant + slave controller, listening for a master (the robot side);
- ``master --device web|omni|scripted``: device + master controller, connecting to a
  slave (the operator side);
- ``teleop``: both on this machine in one command (the slave as a child process).

Each takes the run configuration like ``mmteleop run`` (a case name or a TOML file, and
``--set key=value``). Endpoints default to this machine only (tcp/127.0.0.1:7447); any
other needs ``--tls-dir`` (``mmteleop keys new``). See docs/live.md.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from mmteleop.channel.auth import is_loopback
from mmteleop.cli.run_cmd import add_overrides_argument
from mmteleop.errors import ConfigError, MMTeleopError
from mmteleop.runtime.config import RunConfig, run_config_from_dict
from mmteleop.runtime.realtime import DEFAULT_ENDPOINT, DEFAULT_ROBOT, live_link_config
from mmteleop.runtime.rt_sched import DEFAULT_PRIORITY, RealtimeOptions, check

if TYPE_CHECKING:
    from mmteleop.channel.zenoh import ZenohLinkConfig
    from mmteleop.devices import Device
    from mmteleop.runtime.live_master import MasterHook

MSG_NEEDS_REALTIME = "only with --realtime (the loop thread's real-time scheduling), got {value}"
MSG_SLAVE_EXITED = "the slave process exited with status {rc} before it was ready (see above)"
MSG_SLAVE_SLOW = "the slave process was not ready within {timeout:g} s"
#: How long ``teleop`` waits for its slave to open the link [s].
SLAVE_READY_TIMEOUT = 60.0


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a time in s, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a time > 0 s, got {text!r}")
    return v


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "target",
        nargs="?",
        default=None,
        metavar="CONFIG_OR_CASE",
        help="a case name or a run configuration TOML (default: the default configuration)",
    )
    add_overrides_argument(p)
    p.add_argument(
        "--robot",
        default=DEFAULT_ROBOT,
        help=f"robot name in the Zenoh keys (default {DEFAULT_ROBOT})",
    )
    p.add_argument(
        "--duration",
        type=_positive,
        default=None,
        metavar="S",
        help="stop after S seconds of wall time (default: run until Ctrl-C)",
    )
    p.add_argument(
        "--tls-dir",
        default="",
        metavar="DIR",
        help="mutual TLS and message authentication with what `mmteleop keys new DIR` wrote "
        "(needed for any address off this machine; use a tls/ locator)",
    )
    p.add_argument("--key-file", default="", metavar="FILE", help="the secret (default DIR/secret.key)")
    p.add_argument(
        "--zenoh-config",
        default="",
        metavar="FILE",
        help="a Zenoh configuration (JSON5) under the link's own",
    )
    p.add_argument(
        "--low-latency",
        action="store_true",
        help="Zenoh's low-latency transport: a send writes to the socket in the loop's own "
        "thread, never waiting for Zenoh's transmit thread; used when both ends give it, else "
        "Zenoh falls back to its normal transport (docs/live.md)",
    )


def _realtime_args(p: argparse.ArgumentParser, cpu: bool = True) -> None:
    p.add_argument(
        "--realtime",
        action="store_true",
        help="run the loop thread at SCHED_FIFO, the link's threads below it, the GC off (needs "
        "root, CAP_SYS_NICE or RLIMIT_RTPRIO; refused in one line otherwise; docs/live.md)",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        metavar="N",
        help=f"SCHED_FIFO priority 1-99 with --realtime (default {DEFAULT_PRIORITY})",
    )
    if cpu:
        p.add_argument(
            "--cpu",
            type=int,
            default=None,
            metavar="N",
            help="pin the loop thread to CPU N (with --realtime)",
        )
    p.add_argument("--mlock", action="store_true", help="with --realtime: lock the process' memory")


def _realtime(args: argparse.Namespace) -> RealtimeOptions | None:
    """The ``--realtime`` options, checked now (before a device or the robot starts)."""
    cpu = getattr(args, "cpu", None)
    if not args.realtime:
        for flag, v in (
            ("--rt-priority", args.rt_priority),
            ("--cpu", cpu),
            ("--mlock", args.mlock or None),
        ):
            if v is not None:
                raise ConfigError(flag, MSG_NEEDS_REALTIME.format(value=v))
        return None
    opts = RealtimeOptions(
        priority=DEFAULT_PRIORITY if args.rt_priority is None else args.rt_priority,
        cpu=cpu,
        lock_memory=args.mlock,
    )
    check(opts)
    return opts


def _secured(args: argparse.Namespace, link: ZenohLinkConfig) -> ZenohLinkConfig:
    """``link`` with the security flags, checked (before a device or the robot starts)."""
    link = replace(
        link,
        tls_dir=args.tls_dir,
        key_file=args.key_file,
        zenoh_file=args.zenoh_config,
        low_latency=args.low_latency or link.low_latency,
    )
    link.validate()
    link.secret()
    return link


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``slave``, ``master`` and ``teleop`` commands."""
    from mmteleop.runtime.live_master import DEVICE_KINDS

    kinds = ("web", *DEVICE_KINDS)  # the page is this command line's to compose
    s = sub.add_parser(
        "slave",
        help="run the robot side live: plant + slave controller, waiting for a master",
        description="Run the simulated robot and the slave controller in real time, "
        "listening for a master over Zenoh. Ctrl-C stops the robot, then exits.",
    )
    _common(s)
    s.add_argument(
        "--endpoint",
        "--listen",
        "--connect",
        dest="endpoint",
        default=DEFAULT_ENDPOINT,
        help=f"Zenoh locator to listen on (default {DEFAULT_ENDPOINT}: this machine only)",
    )
    s.add_argument("--stats", default="", metavar="PATH", help="write final statistics (JSON)")
    s.add_argument("--log", default="", metavar="PATH", help="write the time series (.npz)")
    s.add_argument("--ready-file", default="", help=argparse.SUPPRESS)
    _realtime_args(s)
    s.set_defaults(func=cmd_slave)

    m = sub.add_parser(
        "master",
        help="run the operator side live: device + master controller, connecting to a slave",
        description="Read a master device, run the master controller in real time and "
        "drive the slave over Zenoh. Ctrl-C releases the robot, then exits.",
    )
    _common(m)
    _device_args(m, kinds)
    m.add_argument(
        "--endpoint",
        "--connect",
        dest="endpoint",
        default=DEFAULT_ENDPOINT,
        help=f"Zenoh locator of the slave (default {DEFAULT_ENDPOINT})",
    )
    m.add_argument("--name", default="", help="this master's name in messages (default host:pid)")
    m.add_argument(
        "--connect-timeout",
        type=_positive,
        default=5.0,
        metavar="S",
        help="how long to wait for the slave's answer (default 5 s)",
    )
    m.add_argument("--stats", default="", metavar="PATH", help="write final statistics (JSON)")
    m.add_argument("--ready-file", default="", help=argparse.SUPPRESS)
    _realtime_args(m)
    m.set_defaults(func=cmd_master)

    t = sub.add_parser(
        "teleop",
        help="run slave and master together on this machine (start here)",
        description="Start a slave (child process) and a master on this machine, "
        "connected over Zenoh on loopback. With --device web it prints the page's URL.",
    )
    _common(t)
    _device_args(t, kinds)
    t.add_argument(
        "--endpoint",
        default=DEFAULT_ENDPOINT,
        help=f"loopback locator for the pair (default {DEFAULT_ENDPOINT})",
    )
    t.add_argument("--stats-dir", default="", metavar="DIR", help="write slave.json and master.json")
    _realtime_args(t, cpu=False)
    t.set_defaults(func=cmd_teleop)


def _device_args(p: argparse.ArgumentParser, kinds: tuple[str, ...]) -> None:
    p.add_argument(
        "--device",
        choices=kinds,
        default="web",
        help="master device: web (browser page), omni (Phantom Omni, needs OpenHaptics), "
        "scripted (the configuration's [device] input) (default web)",
    )
    p.add_argument("--web-port", type=int, default=8080, help="port of the web device's page (default 8080)")


def open_master_device(kind: str, config: RunConfig, web_port: int) -> tuple[Device, tuple[MasterHook, ...]]:
    """Open the device of ``--device kind`` with the hooks its live master runs each tick.

    ``web``: the page, served by a process of its own
    (:class:`~mmteleop.web.process.PageProcess`), is the device and the hook (it draws
    the robot, applies its settings and Reset); its address is printed. A simulated
    operator (``[device] kind = "operator"``) watches the feedback.
    """
    if kind == "web":
        from mmteleop.web.process import PageProcess

        page = PageProcess(config, port=web_port)
        print(f"open {page.url} in a browser", flush=True)
        return page, (page.on_tick,)
    from mmteleop.devices.operator import SimulatedOperator
    from mmteleop.runtime.live_master import feedback_observer, open_device

    device = open_device(kind, config)
    if isinstance(device, SimulatedOperator):
        return device, (feedback_observer(device.observe),)
    return device, ()


def _config(args: argparse.Namespace) -> RunConfig:
    if args.target is None:
        return run_config_from_dict({}, args.overrides)
    from mmteleop.cli.run_cmd import resolve_config

    return resolve_config(args.target, args.overrides)


def cmd_slave(args: argparse.Namespace) -> int:
    """Run the slave until Ctrl-C/SIGTERM or ``--duration``."""
    from mmteleop.runtime.live_slave import SlaveOptions, run_slave

    config = _config(args)
    link = _secured(args, live_link_config(config, "slave", args.endpoint, args.robot))
    opts = SlaveOptions(
        duration=args.duration,
        stats_path=args.stats,
        log_path=args.log,
        ready_path=args.ready_file,
        realtime=_realtime(args),
    )
    run_slave(config, link, opts)
    return 0


def cmd_master(args: argparse.Namespace) -> int:
    """Run the master until Ctrl-C/SIGTERM or ``--duration``."""
    from mmteleop.runtime.live_master import MasterOptions, run_master

    config = _config(args)
    link = live_link_config(config, "master", args.endpoint, args.robot, args.name, args.connect_timeout)
    link = _secured(args, link)
    realtime = _realtime(args)
    device, hooks = open_master_device(args.device, config, args.web_port)
    opts = MasterOptions(args.duration, args.stats, ready_path=args.ready_file, realtime=realtime)
    run_master(config, link, device, opts, hooks)
    return 0


def _slave_argv(args: argparse.Namespace, ready: str, stats: str) -> list[str]:
    argv = [sys.executable, "-m", "mmteleop", "slave"]
    if args.target is not None:
        argv.append(args.target)
    for o in args.overrides:
        argv += ["--set", o]
    argv += ["--endpoint", args.endpoint, "--robot", args.robot, "--ready-file", ready]
    for flag, v in (
        ("--tls-dir", args.tls_dir),
        ("--key-file", args.key_file),
        ("--zenoh-config", args.zenoh_config),
    ):
        argv += [flag, v] if v else []
    argv += ["--low-latency"] if args.low_latency else []
    if stats:
        argv += ["--stats", stats]
    if args.realtime:
        argv += ["--realtime", *(["--mlock"] if args.mlock else [])]
        argv += ["--rt-priority", str(args.rt_priority)] if args.rt_priority is not None else []
    return argv


def cmd_teleop(args: argparse.Namespace) -> int:
    """Start the slave as a child, wait until it listens, run the master here."""
    from mmteleop.runtime.live_master import MasterOptions, run_master

    config = _config(args)  # refuse a bad configuration before anything starts
    if not is_loopback(args.endpoint):
        raise ConfigError("--endpoint", f"teleop runs on loopback only, got {args.endpoint!r}")
    link = _secured(args, live_link_config(config, "master", args.endpoint, args.robot, "teleop"))
    realtime = _realtime(args)
    device, hooks = open_master_device(args.device, config, args.web_port)
    stats_dir = Path(args.stats_dir) if args.stats_dir else None
    if stats_dir is not None:
        stats_dir.mkdir(parents=True, exist_ok=True)
    slave_stats = str(stats_dir / "slave.json") if stats_dir else ""
    master_stats = str(stats_dir / "master.json") if stats_dir else ""
    with tempfile.TemporaryDirectory(prefix="mmteleop-") as tmp:
        ready = os.path.join(tmp, "slave.ready")
        # The child runs this installation's code (the parent's import path).
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        slave = subprocess.Popen(_slave_argv(args, ready, slave_stats), env=env)
        try:
            try:
                _wait_ready(slave, ready)
            except BaseException:
                device.close()  # run_master closes it from here on
                raise
            opts = MasterOptions(args.duration, master_stats, realtime=realtime)
            run_master(config, link, device, opts, hooks)
        finally:
            _stop_child(slave)
    return 0 if slave.returncode == 0 else 1


def _wait_ready(slave: subprocess.Popen[bytes], ready: str) -> None:
    deadline = time.monotonic() + SLAVE_READY_TIMEOUT
    while not os.path.exists(ready):
        rc = slave.poll()
        if rc is not None:
            raise MMTeleopError(MSG_SLAVE_EXITED.format(rc=rc))
        if time.monotonic() > deadline:
            raise MMTeleopError(MSG_SLAVE_SLOW.format(timeout=SLAVE_READY_TIMEOUT))
        time.sleep(0.02)


def _stop_child(slave: subprocess.Popen[bytes]) -> None:
    # SIGINT as Ctrl-C would (a terminal's Ctrl-C reaches it already): it stops the robot.
    if slave.poll() is None:
        slave.send_signal(signal.SIGINT)
    try:
        slave.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        slave.kill()
        slave.wait()
