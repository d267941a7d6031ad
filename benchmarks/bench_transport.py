"""One-way latency of mmteleop's Zenoh transport against raw Zenoh, side by side.

Two processes on loopback. The parent sends, an echo process answers, the parent times
the round trip and reports half of it (clocks need not agree for that). Two modes,
interleaved in blocks so that drift of the machine's load hits both alike:

- ``raw``: ``put`` of bytes of the size of an encoded MasterCommand (75 B); the echo's
  subscriber (FIFO handler, ``recv()`` in its main thread) answers with bytes of the size
  of an encoded SlaveFeedback (249 B), received the same way. Same publisher settings
  (express, REAL_TIME priority, BLOCK congestion control) as the transport.
- ``mmteleop``: ``MasterLink.send(t, MasterCommand)`` -> the echo's loop
  ``SlaveLink.wait(); receive(t)`` -> ``SlaveLink.send(t, SlaveFeedback)`` -> the
  parent's ``MasterLink.wait(); receive(t)``: encode, Zenoh, decode, guard, clock
  correction, both ways.

Also prints, first, the codec's cost per message (encode + decode) and the hot path of
the links in one process (``send`` and ``receive`` of one message, no network: the
Python work of the transport per call). ``--low-latency`` runs both modes on Zenoh's
low-latency transport (``ZenohLinkConfig.low_latency`` for both sessions; the raw mode
uses the same sessions, so it gets it too). Run:

    PYTHONPATH=src python benchmarks/bench_transport.py [--n 4000] [--block 200] [--low-latency]
"""

from __future__ import annotations

import argparse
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

from mmteleop.channel.codec import decode, encode  # noqa: E402
from mmteleop.channel.message import Message  # noqa: E402
from mmteleop.channel.zenoh_link import MasterLink, SlaveLink, ZenohLinkConfig  # noqa: E402
from mmteleop.control.messages import MasterCommand, SlaveFeedback  # noqa: E402

FB = SlaveFeedback(
    q=np.linspace(0, 1, 10),
    T_world_ee=np.eye(4),
    base_moving=True,
    manipulability=0.3,
    command_age=0.001,
)
CMD = MasterCommand(twist_ee=np.full(6, 0.1), clutch=True)
CMD_BYTES = len(encode(Message(0, 0.0, CMD)))
FB_BYTES = len(encode(Message(0, 0.0, FB)))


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
    """The answering process: raw echo and mmteleop echo, block by block."""
    cfg = ZenohLinkConfig(robot=robot, endpoint=endpoint, sync_timeout=10.0, low_latency=low_latency)
    # Bounded: whatever happens to the parent, this process ends.
    threading.Timer(150.0, os._exit, (2,)).start()
    with SlaveLink(cfg) as slave:
        raw = slave.zenoh_session  # the same session and TCP link the transport uses
        sub = raw.declare_subscriber(f"bench/{robot}/req")
        pub = _raw_publisher(raw, f"bench/{robot}/rep")
        reply = bytes(FB_BYTES)
        last = -1
        deadline = time.monotonic() + 120.0
        for _ in range(n // block):
            for _ in range(block):
                sub.recv()
                pub.put(reply)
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
        link._sync.add(0.0, 0.0, 0.0, 1e-5)  # one exchange: synced, offset 0
    master.holds_robot = True
    slave.lock.holder = master.session
    k = 1024
    arrivals = {
        master: [encode(Message(i, 1.0, FB)) for i in range(k)],
        slave: [encode(Message(i, 1.0, MasterCommand(CMD.twist_ee, True, master.session))) for i in range(k)],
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
            link._inbox.append((state[1], data[i]))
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4000, help="round trips per mode")
    ap.add_argument("--block", type=int, default=200, help="round trips per block")
    ap.add_argument(
        "--low-latency",
        action="store_true",
        help="Zenoh's low-latency transport on both sessions (both modes use it)",
    )
    ap.add_argument("--echo", nargs=2, metavar=("ENDPOINT", "ROBOT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    n = args.n - args.n % args.block
    if args.echo:
        echo(args.echo[0], args.echo[1], n, args.block, args.low_latency)
        return

    print("codec (one process)")
    print(header())
    mfb, mcmd = Message(1, 1.0, FB), Message(1, 1.0, CMD)
    bfb = encode(mfb)
    for name, fn in [
        ("encode SlaveFeedback", lambda: encode(mfb)),
        ("decode SlaveFeedback", lambda: decode(bfb, SlaveFeedback)),
        ("encode+decode SlaveFeedback", lambda: decode(encode(mfb), SlaveFeedback)),
        ("encode+decode MasterCommand", lambda: decode(encode(mcmd), MasterCommand)),
    ]:
        print(row(name, time_calls(fn, n=20000)))
    hot_path(20000)

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # so that the echo is killed
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint, robot = f"tcp/127.0.0.1:{port}", f"bench{os.getpid()}"
    proc = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--n",
            str(n),
            "--block",
            str(args.block),
            "--echo",
            endpoint,
            robot,
        ]
        + (["--low-latency"] if args.low_latency else [])
    )
    raw_us: list[float] = []
    mm_us: list[float] = []
    try:
        ll = args.low_latency
        mcfg = ZenohLinkConfig(robot=robot, endpoint=endpoint, hello_timeout=15.0, low_latency=ll)
        with MasterLink(mcfg) as master:
            master.connect()
            raw = master.zenoh_session  # peers do not relay: use the link's own session
            sub = raw.declare_subscriber(f"bench/{robot}/rep")
            pub = _raw_publisher(raw, f"bench/{robot}/req")
            _wait_matching(pub)
            time.sleep(0.2)
            req = bytes(CMD_BYTES)
            clock = time.perf_counter_ns
            last = -1
            for _ in range(n // args.block):
                for _ in range(args.block):
                    t0 = clock()
                    pub.put(req)
                    sub.recv()
                    raw_us.append((clock() - t0) / 2000.0)
                for _ in range(args.block):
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
    # The first block of each mode includes warm-up: drop it.
    raw_a, mm_a = np.array(raw_us[args.block :]), np.array(mm_us[args.block :])
    print(
        f"\none-way latency on loopback, two processes, {raw_a.size} round trips per mode "
        f"(half the round trip; {CMD_BYTES} B out, {FB_BYTES} B back"
        f"{'; Zenoh low-latency transport' if args.low_latency else ''})"
    )
    print(header())
    print(row("raw zenoh put/subscribe", raw_a))
    print(row("mmteleop ZenohLink", mm_a))
    print(row("added by mmteleop", mm_a - np.median(raw_a)))
    print(
        f"ratio mmteleop / raw: median {np.median(mm_a) / np.median(raw_a):.2f}x, "
        f"p99 {np.percentile(mm_a, 99) / np.percentile(raw_a, 99):.2f}x  (target <= 1.5x)"
    )
    print(f"feedback accepted {st.accepted}, missing {st.missing}, dropped {sum(st.dropped.values())}")


if __name__ == "__main__":
    main()
