"""The Zenoh transport on loopback: flow, ages, clock offset, bad input, master lock, 1 kHz.

Every test listens on 127.0.0.1 only (multicast scouting off) and bounds its loops in
count and time. The last test runs the slave in a second process.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from mmteleop.channel.auth import Mac  # noqa: E402
from mmteleop.channel.codec import encode  # noqa: E402
from mmteleop.channel.message import Delivery, Message  # noqa: E402
from mmteleop.channel.receiver_guard import MSG_MASTER_REFUSED  # noqa: E402
from mmteleop.channel.zenoh import (  # noqa: E402
    MSG_NO_SLAVE,
    MSG_NOT_CONNECTED,
    InjectionConfig,
    MasterLink,
    MasterRefusedError,
    SlaveLink,
    TransportError,
    ZenohLinkConfig,
    zenoh_config,
)
from mmteleop.control.messages import MasterCommand, SlaveFeedback  # noqa: E402
from mmteleop.errors import ConfigError, InvalidInputError  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def cfg() -> ZenohLinkConfig:
    return ZenohLinkConfig(robot=f"test{os.getpid()}", endpoint=f"tcp/127.0.0.1:{free_port()}")


@pytest.fixture
def pair(cfg: ZenohLinkConfig) -> Iterator[tuple[MasterLink, SlaveLink]]:
    with SlaveLink(cfg) as slave, MasterLink(replace(cfg, name="alice")) as master:
        master.connect()
        slave.wait_synced()
        yield master, slave


def cmd(v: float = 0.0) -> MasterCommand:
    return MasterCommand(np.full(6, v / 100), clutch=True)  # within the guard's bounds for v < 1000


FB = SlaveFeedback(q=np.arange(10.0), T_world_ee=np.eye(4), base_moving=False, manipulability=0.2)


def poll(link: MasterLink | SlaveLink, until, timeout: float = 2.0):  # type: ignore[no-untyped-def]
    """Receive until ``until(delivery)`` holds or ``timeout`` [s] passes; the last delivery."""
    deadline = time.monotonic() + timeout
    d = None
    while time.monotonic() < deadline:
        link.wait(0.01)
        d = link.receive(link.clock())
        if d is not None and until(d):
            return d
    return d


def exchange_50(master: MasterLink, slave: SlaveLink) -> tuple[Delivery, Delivery]:
    """Send 50 messages each way, 1 ms apart; the deliveries of the last at each end."""
    for i in range(50):
        master.send(master.clock(), cmd(float(i)))
        slave.send(slave.clock(), replace(FB, manipulability=float(i)))
        time.sleep(0.001)
    d = poll(slave, lambda d: d.message.seq == 49)
    e = poll(master, lambda d: d.message.seq == 49)
    assert d is not None and e is not None
    return d, e


def test_both_channels_deliver_the_newest_message_with_its_age(pair) -> None:  # type: ignore[no-untyped-def]
    master, slave = pair
    d, e = exchange_50(master, slave)
    assert d.message.payload.twist_ee[0] == 49 / 100 and d.message.payload.session == master.session
    assert e.message.payload.manipulability == 49.0
    for link, dl in ((slave, d), (master, e)):
        assert 0.0 <= dl.age < 0.1
        s = link.stats
        assert (s.accepted, s.missing, s.received) == (50, 0, 50)
        assert sum(s.dropped.values()) == 0
    # One clock for both ends here: the offset estimate must be ~0 within its own bound.
    assert abs(master.clock_sync.offset) <= master.clock_sync.uncertainty + 1e-5
    # Age keeps growing while no newer message comes (what the watchdog reads).
    time.sleep(0.02)
    assert slave.receive(slave.clock()).age >= d.age + 0.02  # type: ignore[union-attr]


def test_clocks_that_differ_are_measured_and_ages_corrected(cfg: ZenohLinkConfig) -> None:
    def slave_clock() -> float:
        return time.monotonic() + 1000.0  # the robot's clock is 1000 s ahead

    with SlaveLink(cfg, clock=slave_clock) as slave, MasterLink(cfg) as master:
        master.connect()
        slave.wait_synced()
        assert master.clock_sync.offset == pytest.approx(1000.0, abs=master.clock_sync.uncertainty + 1e-5)
        assert slave.clock_sync.offset == pytest.approx(-1000.0, abs=slave.clock_sync.uncertainty + 1e-5)
        master.send(master.clock(), cmd(1.0))
        slave.send(slave.clock(), FB)
        d = poll(slave, lambda d: True)
        e = poll(master, lambda d: True)
        assert d is not None and e is not None
        assert -slave.clock_sync.uncertainty - 1e-5 <= d.age < 0.1
        assert -master.clock_sync.uncertainty - 1e-5 <= e.age < 0.1
        assert sum(slave.stats.dropped.values()) == 0  # no stamp was taken for the future


def test_second_master_is_refused_until_the_first_leaves(pair, cfg: ZenohLinkConfig) -> None:  # type: ignore[no-untyped-def]
    master, slave = pair
    bob = MasterLink(replace(cfg, name="bob"))
    with bob, pytest.raises(MasterRefusedError) as e:
        bob.connect()
    assert str(e.value) == MSG_MASTER_REFUSED.format(
        robot=cfg.robot, holder_name="alice", name="bob", timeout=cfg.lock_timeout
    )
    assert f"{master.session:x}" not in str(e.value) and slave.lock.refused == 1
    with pytest.raises(TransportError, match=r"does not hold robot .*: call connect\(\) first"):
        bob.send(bob.clock(), cmd())
    master.close()  # says bye
    carol = MasterLink(replace(cfg, name="carol"))
    with carol:
        carol.connect()
        assert slave.lock.holder == carol.session
        carol.send(carol.clock(), cmd(7.0))
        d = poll(slave, lambda d: True)
        assert d is not None and d.message.payload.session == carol.session


def test_bad_messages_on_the_wire_are_dropped_counted_and_never_applied(pair, cfg: ZenohLinkConfig) -> None:  # type: ignore[no-untyped-def]
    master, slave = pair
    raw = zenoh.open(zenoh_config(connect=(cfg.endpoint,)))
    try:
        pub = raw.declare_publisher(f"mmteleop/{cfg.robot}/cmd")
        deadline = time.monotonic() + 2.0
        while not pub.matching_status and time.monotonic() < deadline:
            time.sleep(0.005)
        s = master.session
        now = master.clock()
        seal = master._tx.seal  # this session's key: everything below but the forgeries has it

        def good(seq: int, v: float, t: float = now, session: int = s) -> bytes:
            return encode(Message(seq, t, MasterCommand(np.full(6, v), True, session)))

        wire = [
            seal(good(5, 1.0)),  # accepted
            seal(b"\x01\x01garbage"),  # schema: too short
            seal(good(6, 2.0)[:1] + b"\x07" + good(6, 2.0)[2:]),  # schema: unknown version
            seal(good(5, 3.0)),  # replay of seq 5
            seal(good(4, 3.0)),  # older
            seal(good(7, 3.0, t=now + 10.0)),  # stamped 10 s in the future
            seal(good(8, math.nan)),  # non-finite
            seal(encode(Message(9, now, MasterCommand(np.array([0, 0, 0, math.inf, 0, 0]), True, s)))),
            seal(good(10, 3.0, session=12345)),  # another master
            seal(good(11, 1e6)),  # implausible: finite, but 1e6 m/s
            good(12, 3.0),  # auth: no tag
            seal(good(13, 3.0))[:-1] + b"\x00",  # auth: a wrong tag
            seal(good(14, 3.0) + bytes(5000)),  # oversize
        ]
        for b in wire:
            pub.put(b)
        deadline = time.monotonic() + 2.0
        while slave.stats.received < len(wire) and time.monotonic() < deadline:
            slave.wait(0.01)
            slave.receive(slave.clock())
        st = slave.stats
        assert st.received == len(wire) and st.accepted == 1
        assert st.dropped == {
            "auth": 2,
            "oversize": 1,
            "overflow": 0,
            "schema": 2,
            "non_finite": 2,
            "implausible": 1,
            "not_holder": 1,
            "replay": 2,
            "future": 1,
        }
        d = slave.receive(slave.clock())
        assert d is not None and d.message.seq == 5 and np.all(d.message.payload.twist_ee == 1.0)
    finally:
        raw.close()


def test_injected_delay_holds_messages_back(cfg: ZenohLinkConfig) -> None:
    slow = replace(cfg, inject=InjectionConfig(delay=0.05))
    with SlaveLink(slow) as slave, MasterLink(cfg) as master:
        master.connect()
        slave.wait_synced()
        t_sent = master.clock()
        master.send(t_sent, cmd(1.0))
        seen = None
        deadline = time.monotonic() + 1.0
        while seen is None and time.monotonic() < deadline:
            seen = slave.receive(slave.clock())
            t_seen = slave.clock()
            time.sleep(0.0005)
        assert seen is not None
        assert t_seen - t_sent >= 0.05  # never visible before the injected delay
        assert 0.05 <= seen.age < 0.1  # network delay + injected delay


def test_injected_loss_and_duplication_follow_the_seed(cfg: ZenohLinkConfig) -> None:
    inj = InjectionConfig(loss=0.3, duplicate=0.2, seed=7)
    n = 200
    with SlaveLink(replace(cfg, inject=inj)) as slave, MasterLink(cfg) as master:
        master.connect()
        slave.wait_synced()
        for i in range(n):
            master.send(master.clock(), cmd(float(i)))
            if i % 20 == 0:
                time.sleep(0.002)
        deadline = time.monotonic() + 2.0
        while slave.stats.accepted < n and time.monotonic() < deadline:
            slave.wait(0.01)
            slave.receive(slave.clock())
        st = slave.stats
    # Independent route: the same four draws per message from the same seed.
    u = np.random.default_rng(7).random((n, 4))
    lost = u[:, 0] < 0.3
    assert st.accepted == n and st.lost == int(lost.sum())
    assert st.duplicated == int(((u[:, 2] < 0.2) & ~lost).sum())


def test_a_new_master_never_sees_the_old_ones_held_back_messages(cfg: ZenohLinkConfig) -> None:
    # Messages still held back by the injection when the robot changes hands belong to
    # the old master: never shown. The injected counts carry on over the change, and
    # each holder's injection starts from the seed.
    inj = InjectionConfig(delay=0.3, loss=0.3, seed=5)
    n = 40
    kept = np.random.default_rng(5).random((n, 4))[:, 0] >= 0.3
    with SlaveLink(replace(cfg, inject=inj)) as slave:
        for k, who in enumerate(("alice", "carol"), start=1):
            with MasterLink(replace(cfg, name=who)) as master:
                master.connect()
                slave.wait_synced()
                for i in range(n):
                    master.send(master.clock(), cmd(float(i)))
                deadline = time.monotonic() + 2.0
                while slave.stats.accepted < k * n and time.monotonic() < deadline:
                    slave.wait(0.01)
                    d = slave.receive(slave.clock())
                    assert d is None or d.message.payload.session == master.session
                if who == "carol":  # alice's messages were due before carol's: none shows
                    seen = []
                    deadline = time.monotonic() + 2.0
                    while (not seen or seen[-1] < np.flatnonzero(kept)[-1]) and time.monotonic() < deadline:
                        time.sleep(0.005)
                        d = slave.receive(slave.clock())
                        if d is not None:
                            assert d.message.payload.session == master.session
                            seen.append(d.message.seq)
                    assert seen and seen[-1] == np.flatnonzero(kept)[-1]
        st = slave.stats
    assert st.accepted == 2 * n and st.lost == 2 * int((~kept).sum())


def test_misuse_gets_clear_errors(cfg: ZenohLinkConfig) -> None:
    with pytest.raises(ConfigError, match="'robot': expected a non-empty name without any of"):
        MasterLink(replace(cfg, robot="a/b"))
    with pytest.raises(ConfigError, match="'loss': expected a probability in"):
        SlaveLink(replace(cfg, inject=InjectionConfig(loss=1.0)))
    with MasterLink(replace(cfg, hello_timeout=0.2)) as lonely:
        with pytest.raises(TransportError) as e:
            lonely.connect()
        assert str(e.value) == MSG_NO_SLAVE.format(
            key=f"mmteleop/{cfg.robot}/control/hello",
            timeout=0.2,
            robot=cfg.robot,
            endpoint=cfg.endpoint,
        )
        with pytest.raises(TransportError) as e2:
            lonely.send(lonely.clock(), cmd())
        assert str(e2.value) == MSG_NOT_CONNECTED.format(session=lonely.session, robot=cfg.robot)
        with pytest.raises(
            InvalidInputError,
            match="argument 'payload': expected a MasterCommand; got SlaveFeedback",
        ):
            lonely.send(0.0, FB)  # type: ignore[arg-type]
        lonely.receive(5.0)
        with pytest.raises(InvalidInputError, match="argument 't': expected a finite time"):
            lonely.receive(4.0)


SLAVE_PROGRAM = textwrap.dedent(
    """
    import json, sys, time
    import numpy as np
    from mmteleop.channel.zenoh import SlaveLink, ZenohLinkConfig
    from mmteleop.control.messages import SlaveFeedback

    endpoint, robot, n, limit = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    cfg = ZenohLinkConfig(robot=robot, endpoint=endpoint, sync_timeout=10.0)
    fb = SlaveFeedback(np.zeros(10), np.eye(4), False, 0.2)
    last, in_order, ages = -1, True, []
    with SlaveLink(cfg) as link:
        deadline = time.monotonic() + limit
        nxt = time.monotonic()
        while time.monotonic() < deadline and last < n - 1:
            t = link.clock()
            d = link.receive(t)
            if d is not None:
                in_order &= d.message.seq >= last
                last = d.message.seq
                ages.append(d.age)
                link.send(t, fb)  # 1 kHz back while the master is there
            nxt += 0.001
            time.sleep(max(0.0, nxt - time.monotonic()))
        time.sleep(0.2)
        s = link.stats
        print(json.dumps(dict(sent=s.sent, accepted=s.accepted, missing=s.missing,
                              dropped=s.dropped, last=last, in_order=in_order,
                              age_median=float(np.median(ages)) if ages else None)), flush=True)
    """
)


def test_two_processes_at_1khz_both_ways_lose_nothing(cfg: ZenohLinkConfig) -> None:
    n = 3000  # 3 s at 1 kHz
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen(
        [sys.executable, "-c", SLAVE_PROGRAM, cfg.endpoint, cfg.robot, str(n), "12"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        with MasterLink(replace(cfg, hello_timeout=10.0)) as master:
            master.connect()
            last, in_order = -1, True
            t_start = time.monotonic()
            nxt = t_start
            for _ in range(n):
                t = master.clock()
                master.send(t, cmd(1.0))
                d = master.receive(t)
                if d is not None:
                    in_order &= d.message.seq >= last
                    last = d.message.seq
                nxt += 0.001
                time.sleep(max(0.0, nxt - time.monotonic()))
            out, err = proc.communicate(timeout=15)
            master.receive(master.clock())  # what the slave sent last
            ms = master.stats
        assert proc.returncode == 0, err
        sl = json.loads(out.strip().splitlines()[-1])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    # how well the 1 kHz pace and the latency hold is measured by benchmarks/bench_transport.py
    # Forward: every command arrived, in order, none dropped.
    assert (sl["accepted"], sl["missing"], sl["last"], sl["in_order"]) == (n, 0, n - 1, True), sl
    assert sum(sl["dropped"].values()) == 0
    # Backward: every feedback message the slave sent arrived, in order.
    assert sl["sent"] > 0  # how many the slave's loop managed is bench_transport's figure
    assert (ms.accepted, ms.missing, in_order) == (sl["sent"], 0, True), (ms.dropped, ms, sl)
    assert sum(ms.dropped.values()) == 0
    assert sl["age_median"] >= 0.0


def test_wait_is_bounded_and_wakes_on_arrival(pair) -> None:  # type: ignore[no-untyped-def]
    master, slave = pair
    assert not slave.wait(0.05)  # nothing sent: gives up (False) after its timeout
    master.send(master.clock(), cmd(3.0))
    assert slave.wait(30.0)  # True: woken by the arrival (a timeout returns False)
    d = slave.receive(slave.clock())
    assert d is not None and d.message.payload.twist_ee[0] == 3 / 100
    assert slave.stats.received == 1  # the wake-up samples of wait() are not messages


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def __bool__(self) -> bool:
        return bool(self._data)

    def to_bytes(self) -> bytes:
        return self._data


class _Ring:
    """Stands in for Zenoh's ring: each take lets the clock run on, as if it arrived then."""

    def __init__(self, clock: list[float], items: list[bytes]) -> None:
        self.clock, self.items = clock, list(items)

    def try_recv(self) -> _Sample | None:
        if not self.items:
            return None
        self.clock[0] += 0.25  # this sample lands now, during the drain
        return _Sample(self.items.pop(0))


def test_arrivals_are_stamped_after_they_are_taken_never_before() -> None:
    # A message that lands while the ring is drained must not get an arrival time
    # earlier than its arrival (it would look as if it came from the future).
    now = [10.0]
    link = SlaveLink(ZenohLinkConfig(robot="stamp"), clock=lambda: now[0])
    link._rx = mac = Mac(b"k")
    link._data = _Ring(now, [mac.seal(b"a"), b"", mac.seal(b"b"), mac.seal(b"c")])  # b"": a wake-up
    link._take_arrivals()
    stamps = [t for t, _ in link._inbox]
    assert [d for _, d in link._inbox] == [b"a", b"b", b"c"]
    assert min(stamps) >= 11.0  # the last take happened at 11.0


@pytest.mark.parametrize("master_low_latency", [True, False])
def test_low_latency_transport_delivers_both_ways(cfg: ZenohLinkConfig, master_low_latency: bool) -> None:
    # Both ends low-latency, and a slave that enables it with a master that does not
    # (Zenoh then falls back to its usual transport): the link works the same either way.
    slave_cfg = replace(cfg, low_latency=True)
    with SlaveLink(slave_cfg) as slave, MasterLink(replace(cfg, low_latency=master_low_latency)) as master:
        master.connect()
        slave.wait_synced()
        d, e = exchange_50(master, slave)
        assert d.message.payload.twist_ee[0] == 49 / 100
        assert e.message.payload.manipulability == 49.0
        for link in (slave, master):
            s = link.stats
            assert (s.accepted, s.missing, s.received, sum(s.dropped.values())) == (50, 0, 50, 0)


def test_low_latency_config_turns_qos_off_as_zenoh_requires(cfg: ZenohLinkConfig) -> None:
    on = zenoh_config(listen=("tcp/127.0.0.1:0",), low_latency=True)
    off = zenoh_config(listen=("tcp/127.0.0.1:0",))
    assert json.loads(on.get_json("transport/unicast/lowlatency")) is True
    assert json.loads(on.get_json("transport/unicast/qos/enabled")) is False
    assert json.loads(off.get_json("transport/unicast/lowlatency")) is False
    assert json.loads(off.get_json("transport/unicast/qos/enabled")) is True
    with pytest.raises(ConfigError, match="'low_latency': expected a bool, got 'yes'"):
        replace(cfg, low_latency="yes").validate()  # type: ignore[arg-type]
