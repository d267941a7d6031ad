"""One-way latency of mmteleop's Zenoh transport against raw Zenoh, side by side.

Two processes on loopback. The parent sends, an echo process answers, the parent times
the round trip and reports half of it (clocks need not agree for that). Three modes,
interleaved in blocks so that drift of the machine's load hits all alike:

- ``raw``: ``put`` of bytes of the size of an encoded MasterCommand (203 B); the echo's
  subscriber (FIFO handler, ``recv()`` in its main thread) answers with bytes of the size
  of an encoded SlaveFeedback (313 B), received the same way. Same publisher settings
  (express, REAL_TIME priority, BLOCK congestion control) as the transport.
- ``floor``: as raw, with real encoded messages, and each receiver does the least any
  Python receiver of them must: take the bytes, unpack the header, copy the arrays into
  numpy. No checks, no clock correction, no message objects: a bound from below for a
  transport written in Python on the Zenoh bindings.
- ``mmteleop``: ``MasterLink.send(t, MasterCommand)`` -> the echo's loop
  ``SlaveLink.wait(); receive(t)`` -> ``SlaveLink.send(t, SlaveFeedback)`` -> the
  parent's ``MasterLink.wait(); receive(t)``: encode, Zenoh, decode, guard, clock
  correction, both ways.

The machine's CPUs decide much of the raw latency, so each measurement pins both
processes (and the Zenoh threads they start) by a placement, each in a fresh pair of
processes: ``split``, one CPU each, as two machines would be; ``same``, both on one
CPU, where every microsecond of work on either side lies on the round trip; ``free``,
no pinning, the scheduler moves threads between CPUs. ``--placement`` picks one
(default: all three, one after the other).

Also prints, first, the codec's cost per message (encode + decode) and the hot path of
the links in one process (``send`` and ``receive`` of one message, no network: the
Python work of the transport per call). ``--low-latency`` runs every mode on Zenoh's
low-latency transport (``ZenohLinkConfig.low_latency`` for both sessions; raw and floor
use the same sessions, so they get it too). ``--python-codec`` runs everything on
codec's Python functions in place of their C versions (``mmteleop.channel._wire``), for
the figures before and after it. Run:

    PYTHONPATH=src python benchmarks/bench_transport.py [--n 4000] [--block 200]
        [--placement all|split|same|free] [--low-latency] [--python-codec]
"""

from __future__ import annotations

import argparse
import hmac
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from _timing import header, row, time_calls  # noqa: E402

from mmteleop.channel import codec, intake  # noqa: E402
from mmteleop.channel.auth import TAG_SIZE, Mac, session_macs  # noqa: E402
from mmteleop.channel.codec import _HEAD as HEAD  # noqa: E402  (schema, version, seq, t_send)
from mmteleop.channel.codec import decode, encode  # noqa: E402
from mmteleop.channel.message import Message  # noqa: E402
from mmteleop.channel.zenoh import MasterLink, SlaveLink, ZenohLinkConfig  # noqa: E402
from mmteleop.channel.zenoh import endpoint as zenoh_endpoint  # noqa: E402
from mmteleop.control.messages import MasterCommand, SlaveFeedback  # noqa: E402

FB = SlaveFeedback(
    q=np.linspace(0, 1, 10),
    T_world_ee=np.eye(4),
    base_moving=True,
    manipulability=0.3,
    command_age=0.001,
)
CMD = MasterCommand(twist_ee=np.full(6, 0.1), clutch=True)
CMD_BYTES = len(encode(Message(0, 0.0, CMD))) + TAG_SIZE  # as the link puts them: with their tag
FB_BYTES = len(encode(Message(0, 0.0, FB))) + TAG_SIZE
MODES = ("raw", "floor", "mmteleop")
PLACEMENTS = ("split", "same", "free")


def use_python_codec() -> None:
    """Put codec's Python functions back where the C versions were bound (this process)."""
    for module in (codec, intake, zenoh_endpoint):
        for name, fn in codec.PYTHON_HOT_PATH.items():
            if hasattr(module, name):
                setattr(module, name, fn)


def placement_cpus(placement: str, cpus: list[int]) -> tuple[set[int], set[int]]:
    """CPUs of (the sending parent, the echo) for ``placement`` on the CPUs ``cpus``."""
    if placement == "split":
        return {cpus[0]}, {cpus[1]}
    if placement == "same":
        return {cpus[0]}, {cpus[0]}
    return set(cpus), set(cpus)


def _raw_publisher(session, key: str):  # type: ignore[no-untyped-def]
    import zenoh

    return session.declare_publisher(
        key,
        express=True,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.REAL_TIME,
    )


def _wait_matching(pub, timeout: float = 5.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not pub.matching_status and time.monotonic() < deadline:
        time.sleep(0.005)


def echo(endpoint: str, robot: str, n: int, block: int, low_latency: bool) -> None:
    """The answering process: raw, floor and mmteleop echo, block by block."""
    cfg = ZenohLinkConfig(robot=robot, endpoint=endpoint, sync_timeout=10.0, low_latency=low_latency)
    # Bounded: whatever happens to the parent, this process ends.
    threading.Timer(150.0, os._exit, (2,)).start()
    with SlaveLink(cfg) as slave:
        raw = slave.zenoh_session  # the same session and TCP link the transport uses
        sub = raw.declare_subscriber(f"bench/{robot}/req")
        pub = _raw_publisher(raw, f"bench/{robot}/rep")
        reply = bytes(FB_BYTES)
        fb = encode(Message(0, 1.0, FB))
        head, frombuffer = HEAD.unpack_from, np.frombuffer
        last = -1
        deadline = time.monotonic() + 120.0
        for _ in range(n // block):
            for _ in range(block):
                sub.recv()
                pub.put(reply)
            for _ in range(block):
                data = sub.recv().payload.to_bytes()
                head(data)
                frombuffer(data, "<f8", 6, HEAD.size).copy()
                pub.put(fb)
            done = 0
            while done < block and time.monotonic() < deadline:
                slave.wait(1.0)
                t = slave.clock()
                d = slave.receive(t)
                if d is not None and d.message.seq != last:
                    last = d.message.seq
                    slave.send(t, FB)
                    done += 1
        time.sleep(0.2)
    os._exit(0)  # the watchdog timer would otherwise keep the process alive


class _NoNetwork:
    """In place of Zenoh's ring and publisher for the hot-path table: nothing arrives
    through it and what is put goes nowhere, so the table shows the link's own Python
    work per call and nothing of Zenoh's."""

    def try_recv(self) -> None:
        return None

    def put(self, data: bytes) -> None:
        pass


def hot_path(n: int) -> None:
    """Time send() and receive() of unopened links, the Zenoh calls left out.

    Each receive finds one fresh arrival in the inbox (as after a wait()); the stream
    restarts every 1024 messages so that the bytes stay few and cached.
    """
    master, slave = MasterLink(ZenohLinkConfig()), SlaveLink(ZenohLinkConfig())
    for link in (master, slave):
        link._data = link._pub = _NoNetwork()
        link.clock_sync.add(0.0, 0.0, 0.0, 1e-5)  # one exchange: synced, offset 0
    master.holds_robot = True
    slave.lock.holder = master.session
    m2s, s2m = session_macs(b"bench", master.session, 1, 2)  # a session, as after a grant
    master._tx, master._rx, slave._rx, slave._tx = m2s, s2m, m2s, s2m
    k = 1024
    arrivals = {
        master: [s2m.seal(encode(Message(i, 1.0, FB))) for i in range(k)],
        slave: [
            m2s.seal(encode(Message(i, 1.0, MasterCommand(CMD.twist_ee, True, master.session))))
            for i in range(k)
        ],
    }

    def receiving(link: MasterLink | SlaveLink):  # type: ignore[no-untyped-def]
        state = [0, 10.0]
        data = arrivals[link]

        def one() -> None:
            i = state[0]
            state[0] = (i + 1) % k
            state[1] += 1e-6
            if i == 0:  # the stream starts again
                link._guard.last_seq, link._current = -1, None
            link._admit(state[1], [data[i]])  # the tag checked, as a take from the ring
            link.receive(state[1])

        return one

    def sending(link: MasterLink | SlaveLink, payload: object):  # type: ignore[no-untyped-def]
        state = [10.0]

        def one() -> None:
            state[0] += 1e-6
            link.send(state[0], payload)  # type: ignore[arg-type]

        return one

    print("\nhot path per call (one process, links not opened, the Zenoh calls left out)")
    print(header())
    for name, fn in [
        ("MasterLink.send(MasterCommand)", sending(master, CMD)),
        ("SlaveLink.send(SlaveFeedback)", sending(slave, FB)),
        ("MasterLink.receive (1 feedback)", receiving(master)),
        ("SlaveLink.receive (1 command)", receiving(slave)),
    ]:
        print(row(name, time_calls(fn, n=n)))


def measure(
    placement: str, n: int, block: int, low_latency: bool, python_codec: bool
) -> dict[str, list[float]]:
    """One-way latencies [us] of every mode, the echo started here, both pinned."""
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # so that the echo is killed
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint, robot = f"tcp/127.0.0.1:{port}", f"bench{os.getpid()}"
    proc = subprocess.Popen(
        [sys.executable, __file__, "--n", str(n), "--block", str(block), "--placement", placement]
        + ["--echo", endpoint, robot]
        + (["--low-latency"] if low_latency else [])
        + (["--python-codec"] if python_codec else [])
    )
    out: dict[str, list[float]] = {m: [] for m in MODES}
    raw_us, floor_us, mm_us = out["raw"], out["floor"], out["mmteleop"]
    try:
        mcfg = ZenohLinkConfig(robot=robot, endpoint=endpoint, hello_timeout=15.0, low_latency=low_latency)
        with MasterLink(mcfg) as master:
            master.connect()
            raw = master.zenoh_session  # peers do not relay: use the link's own session
            sub = raw.declare_subscriber(f"bench/{robot}/rep")
            pub = _raw_publisher(raw, f"bench/{robot}/req")
            _wait_matching(pub)
            time.sleep(0.2)
            req = bytes(CMD_BYTES)
            cmd = encode(Message(0, 1.0, CMD))
            head, frombuffer = HEAD.unpack_from, np.frombuffer
            clock = time.perf_counter_ns
            last = -1
            for _ in range(n // block):
                for _ in range(block):
                    t0 = clock()
                    pub.put(req)
                    sub.recv()
                    raw_us.append((clock() - t0) / 2000.0)
                for _ in range(block):
                    t0 = clock()
                    pub.put(cmd)
                    data = sub.recv().payload.to_bytes()
                    head(data)
                    frombuffer(data, "<f8", 26, HEAD.size).copy()
                    floor_us.append((clock() - t0) / 2000.0)
                for _ in range(block):
                    t0 = clock()
                    master.send(master.clock(), CMD)
                    deadline = time.monotonic() + 2.0
                    while time.monotonic() < deadline:
                        master.wait(0.5)
                        d = master.receive(master.clock())
                        if d is not None and d.message.seq != last:
                            last = d.message.seq
                            break
                    mm_us.append((clock() - t0) / 2000.0)
            st = master.stats
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    if st.accepted != n or sum(st.dropped.values()):
        raise SystemExit(f"feedback accepted {st.accepted} of {n}, dropped {dict(st.dropped)}: not clean")
    # The first block of each mode includes warm-up: drop it.
    return {m: v[block:] for m, v in out.items()}


def _pin(cpus: set[int]) -> None:
    # Before any Zenoh session opens: the threads Zenoh starts inherit it.
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cpus)


def _report(placement: str, cpus: tuple[set[int], set[int]], res: dict[str, np.ndarray], ll: bool) -> None:
    raw = res["raw"]
    print(
        f"\none-way latency, placement {placement!r} (sender on CPUs {sorted(cpus[0])}, echo on "
        f"{sorted(cpus[1])}), {raw.size} round trips per mode (half the round trip; {CMD_BYTES} B "
        f"out, {FB_BYTES} B back{'; Zenoh low-latency transport' if ll else ''})"
    )
    print(header())
    print(row("raw zenoh put/subscribe", raw))
    print(row("floor (unpack + copy, no checks)", res["floor"]))
    print(row("mmteleop ZenohLink", res["mmteleop"]))
    print(row("added by mmteleop", res["mmteleop"] - np.median(raw)))


def _ratios(res: dict[str, np.ndarray], mode: str) -> tuple[float, float]:
    a, raw = res[mode], res["raw"]
    return float(np.median(a) / np.median(raw)), float(np.percentile(a, 99) / np.percentile(raw, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4000, help="round trips per mode")
    ap.add_argument("--block", type=int, default=200, help="round trips per block")
    ap.add_argument(
        "--placement",
        choices=("all",) + PLACEMENTS,
        default="all",
        help="where the two processes run: one CPU each, one CPU for both, unpinned (default: all)",
    )
    ap.add_argument(
        "--low-latency",
        action="store_true",
        help="Zenoh's low-latency transport on both sessions (every mode uses it)",
    )
    ap.add_argument(
        "--python-codec",
        action="store_true",
        help="codec's Python functions in place of their C versions (the figures before them)",
    )
    ap.add_argument("--echo", nargs=2, metavar=("ENDPOINT", "ROBOT"), help=argparse.SUPPRESS)
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    n = args.n - args.n % args.block
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if args.python_codec:
        use_python_codec()
    if args.echo or args.measure:
        if args.placement != "free":
            # The pinning of this pair was checked by the parent (it needs two CPUs for split).
            sender, answerer = placement_cpus(args.placement, json.loads(os.environ["BENCH_CPUS"]))
            _pin(answerer if args.echo else sender)
        if args.echo:
            echo(args.echo[0], args.echo[1], n, args.block, args.low_latency)
        else:
            print(json.dumps(measure(args.placement, n, args.block, args.low_latency, args.python_codec)))
        return

    compiled = codec.COMPILED and not args.python_codec
    print(f"byte layer: {'C (mmteleop.channel._wire)' if compiled else 'Python (codec.py)'}\n")
    print("codec (one process)")
    print(header())
    mfb, mcmd = Message(1, 1.0, FB), Message(1, 1.0, CMD)
    bfb, bcmd, mac = encode(mfb), encode(mcmd), Mac(bytes(32))
    scmd = mac.seal(bcmd)
    for name, fn in [
        ("tag MasterCommand (seal, BLAKE2b)", lambda: mac.seal(bcmd)),
        ("check MasterCommand's tag (open)", lambda: mac.open(scmd)),
        ("tag + check SlaveFeedback", lambda: mac.open(mac.seal(bfb))),
        ("same with HMAC-SHA256 (not used)", lambda: hmac.digest(b"k" * 32, bcmd, "sha256")),
        ("encode SlaveFeedback", lambda: encode(mfb)),
        ("decode SlaveFeedback", lambda: decode(bfb, SlaveFeedback)),
        ("encode+decode SlaveFeedback", lambda: decode(encode(mfb), SlaveFeedback)),
        ("encode+decode MasterCommand", lambda: decode(encode(mcmd), MasterCommand)),
    ]:
        print(row(name, time_calls(fn, n=20000)))
    hot_path(20000)

    placements = PLACEMENTS if args.placement == "all" else (args.placement,)
    summary = []
    for placement in placements:
        need = {"split": 2, "same": 1, "free": 0}[placement]
        if len(cpus) < need:
            why = "no CPU affinity on this system" if not cpus else f"{len(cpus)} CPU only for this process"
            print(f"\nplacement {placement!r} skipped: {why}")
            continue
        # Each placement in a fresh pair of processes: Zenoh's runtime threads, once
        # started, keep the CPUs they started on.
        cmd = [sys.executable, __file__, "--measure", "--n", str(n), "--block", str(args.block)]
        cmd += ["--placement", placement] + (["--low-latency"] if args.low_latency else [])
        cmd += ["--python-codec"] if args.python_codec else []
        env = dict(os.environ, BENCH_CPUS=json.dumps(cpus))
        done = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True, check=True, timeout=300)
        res = {m: np.array(v) for m, v in json.loads(done.stdout.strip().splitlines()[-1]).items()}
        _report(placement, placement_cpus(placement, cpus), res, args.low_latency)
        summary.append((placement, np.median(res["raw"]), _ratios(res, "floor"), _ratios(res, "mmteleop")))

    print("\nratio to raw, median / p99 (target for mmteleop: <= 1.5x)")
    print(f"{'placement':<10s} {'raw median [us]':>16s} {'floor':>14s} {'mmteleop':>14s}  target")
    for placement, raw_med, (fm, fp), (mm, mp) in summary:
        ok = "met" if mm <= 1.5 and mp <= 1.5 else ("median met" if mm <= 1.5 else "missed")
        print(f"{placement:<10s} {raw_med:16.1f} {fm:6.2f}x /{fp:5.2f}x {mm:6.2f}x /{mp:5.2f}x  {ok}")


if __name__ == "__main__":
    main()
