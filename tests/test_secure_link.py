"""The secure link (issue #13): keys, refusals off loopback, TLS, tags, bounded input, an attack.

Everything runs on loopback, in real processes where the issue's findings were made with
processes (``mmteleop slave``/``master``, and a third program that attacks), each bounded
in count and time.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_file

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from mmteleop.channel.auth import load_secret  # noqa: E402
from mmteleop.channel.zenoh import (  # noqa: E402
    MSG_NO_SLAVE,
    MasterLink,
    SlaveLink,
    TransportError,
    ZenohLinkConfig,
)
from mmteleop.channel.zenoh.config import MSG_INSECURE  # noqa: E402
from mmteleop.cli import main  # noqa: E402
from mmteleop.control.messages import MasterCommand  # noqa: E402
from mmteleop.errors import ConfigError  # noqa: E402

ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("keys") / "lab"
    assert main(["keys", "new", str(d)]) == 0
    return d


class Procs:
    """Child processes of one test, killed at the end whatever happens."""

    def __init__(self) -> None:
        self.all: list[subprocess.Popen[str]] = []

    def start(self, *argv: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(
            [sys.executable, *argv], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.all.append(p)
        return p

    def kill_all(self) -> None:
        for p in self.all:
            if p.poll() is None:
                p.kill()
            p.communicate(timeout=10)


@pytest.fixture
def procs() -> Iterator[Procs]:
    ps = Procs()
    try:
        yield ps
    finally:
        ps.kill_all()


def stop(proc: subprocess.Popen[str], timeout: float = 20.0) -> str:
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return err


# ----------------------------------------------------------------------- keys, refusals


def test_keys_new_writes_owner_only_files_that_load_and_never_overwrites(keys: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from cryptography import x509

    files = sorted(p.name for p in keys.iterdir())
    assert files == ["ca.pem", "master.key", "master.pem", "secret.key", "slave.key", "slave.pem"]
    assert all((keys / f).stat().st_mode & 0o777 == 0o600 for f in files)
    assert len(load_secret(keys / "secret.key")) == 32
    ca = x509.load_pem_x509_certificate((keys / "ca.pem").read_bytes())
    for role in ("slave", "master"):
        c = x509.load_pem_x509_certificate((keys / f"{role}.pem").read_bytes())
        c.verify_directly_issued_by(ca)  # raises if the CA did not sign it
    san = x509.load_pem_x509_certificate((keys / "slave.pem").read_bytes()).extensions
    names = san.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in names.get_values_for_type(x509.DNSName)
    assert main(["keys", "new", str(keys)]) == 2  # nothing is overwritten
    assert "nothing is overwritten" in capsys.readouterr().err
    loose = keys.parent / "loose.key"
    shutil.copy(keys / "secret.key", loose)
    loose.chmod(0o644)
    with pytest.raises(ConfigError, match=r"expected mode 0600 \(owner only\), got mode 0644"):
        load_secret(loose)


#: The message of the issue's case, pinned.
PINNED = (
    "mmteleop: error: configuration 'endpoint': 'tcp/0.0.0.0:7447' is not a loopback address: "
    "refusing an unauthenticated, unencrypted link; give --tls-dir DIR (written by `mmteleop "
    "keys new DIR`) and a tls/ locator, e.g. 'tls/192.168.1.10:7447' (or --key-file FILE and "
    "--zenoh-config FILE with Zenoh's TLS settings)"
)


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/0.0.0.0:7447",
        "tcp/[::]:7447",
        "udp/192.168.1.10:7447",
        "quic/10.0.0.2:7447",
        "tls/robot.lan:7447",
    ],
)
def test_an_address_off_this_machine_without_authentication_refuses_to_start(endpoint: str, capsys) -> None:  # type: ignore[no-untyped-def]
    for argv in (["slave"], ["master", "--device", "scripted"]):
        assert main([*argv, "--endpoint", endpoint, "--duration", "0.1"]) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err == f"mmteleop: error: {ConfigError('endpoint', MSG_INSECURE.format(endpoint=endpoint))}"
    if endpoint == "tcp/0.0.0.0:7447":
        assert err == PINNED


def test_a_secret_without_encryption_is_not_enough_off_loopback(keys: Path) -> None:
    cfg = ZenohLinkConfig(endpoint="tcp/192.168.1.10:7447", tls_dir=str(keys))
    with pytest.raises(ConfigError, match="is not a loopback address"):
        cfg.validate()
    replace(cfg, endpoint="tls/192.168.1.10:7447").validate()  # what docs/live.md says to give
    ZenohLinkConfig().validate()  # loopback, nothing configured: the zero-setup default


# ------------------------------------------------------------- TLS and tags, two processes


def test_tls_and_tags_between_two_processes_and_a_wrong_key_is_refused(
    keys: Path, tmp_path: Path, procs: Procs
) -> None:
    ep, robot = f"tls/127.0.0.1:{free_port()}", f"tls{os.getpid()}"
    common = ["--endpoint", ep, "--robot", robot]
    slave = procs.start(
        "-m", "mmteleop", "slave", *common, "--tls-dir", str(keys),
        "--stats", str(tmp_path / "s.json"), "--ready-file", str(tmp_path / "s.rdy"),
    )  # fmt: skip
    wait_file(tmp_path / "s.rdy", slave)
    master = procs.start(
        "-m", "mmteleop", "master", *common, "--tls-dir", str(keys), "--device", "scripted",
        "--duration", "2", "--stats", str(tmp_path / "m.json"), "--connect-timeout", "20",
    )  # fmt: skip
    _, err = master.communicate(timeout=60)
    assert master.returncode == 0, err
    assert f"connected: holds robot '{robot}'" in err

    # The right certificates but another secret: TLS lets it in, the hello is unanswered.
    wrong = tmp_path / "wrong"
    assert main(["keys", "new", str(tmp_path / "other")]) == 0
    shutil.copytree(keys, wrong)
    (wrong / "secret.key").unlink()
    shutil.copy2(tmp_path / "other" / "secret.key", wrong / "secret.key")
    for tls_dir in (wrong, tmp_path / "other"):  # ... and a foreign CA: TLS itself refuses
        cfg = ZenohLinkConfig(robot=robot, endpoint=ep, tls_dir=str(tls_dir), hello_timeout=1.0)
        with MasterLink(cfg) as m, pytest.raises(TransportError) as e:
            m.connect()
        assert str(e.value) == MSG_NO_SLAVE.format(
            key=f"mmteleop/{robot}/control/hello", timeout=1.0, robot=robot, endpoint=ep
        )
    stop(slave)
    s, m = (json.loads((tmp_path / f).read_text()) for f in ("s.json", "m.json"))
    assert s["masters"] == {"grants": 1, "refused": 0}
    assert s["commands"]["accepted"] > 500 and s["commands"]["missing"] == 0
    assert m["feedback"]["accepted"] > 500 and sum(m["feedback"]["dropped"].values()) == 0
    assert s["commands"]["dropped"]["auth"] >= 1  # the wrong secret's hellos


# ---------------------------------------------------------------- replays of a recording


def test_a_recorded_session_replays_into_nothing(tmp_path: Path) -> None:
    assert main(["keys", "new", str(tmp_path / "k")]) == 0
    cfg = ZenohLinkConfig(robot=f"rec{os.getpid()}", endpoint=f"tcp/127.0.0.1:{free_port()}")
    cfg = replace(cfg, key_file=str(tmp_path / "k" / "secret.key"))
    tape: list[tuple[str, bytes]] = []
    with SlaveLink(cfg) as slave:
        with MasterLink(replace(cfg, name="alice")) as alice:
            # Everything alice puts, as an eavesdropper on her wire would see it.
            for key in OUTBOUND:
                alice.zenoh_session.declare_subscriber(
                    f"mmteleop/{cfg.robot}/{key}",
                    lambda s: tape.append((str(s.key_expr), s.payload.to_bytes())),
                )
            alice.connect()
            for i in range(20):
                alice.send(alice.clock(), MasterCommand(np.full(6, 0.01 * i), True))
                time.sleep(0.002)
            time.sleep(0.3)
            slave.receive(slave.clock())
        assert {k.split("/", 2)[2] for k, _ in tape} == set(OUTBOUND)  # hellos + bye, commands, pings, pongs
        # A replayed first hello is answered with a fresh challenge (that only the secret's
        # holder can answer); everything else is dropped.
        firsts = sum(k.endswith("hello") and len(d) > 60 and d[34:42] == bytes(8) for k, d in tape)
        with MasterLink(replace(cfg, name="carol")) as carol:
            carol.connect()
            before = slave.stats
            raw = zenoh.open(zenoh_config_for(cfg))
            try:
                time.sleep(0.3)
                for key, data in tape:
                    raw.put(key, data)
                time.sleep(0.5)
                d = slave.receive(slave.clock())
            finally:
                raw.close()
            after = slave.stats
            assert slave.lock.holder == carol.session and slave.lock.grants == 2
            assert after.accepted == before.accepted and d is None  # nothing of alice's applies
            new = {k: after.dropped[k] - before.dropped[k] for k in after.dropped}
            assert sum(new.values()) == len(tape) - firsts, (new, len(tape), firsts)
            assert new["replay"] >= 1 and new["auth"] >= 20  # spent challenges; another session's tags


OUTBOUND = ("cmd", "control/hello", "ping/master", "pong/slave")  # what a master puts


def zenoh_config_for(cfg: ZenohLinkConfig):  # type: ignore[no-untyped-def]
    from mmteleop.channel.zenoh import zenoh_config

    return zenoh_config(connect=(cfg.endpoint,))


# ----------------------------------------------------------------- a third process attacks

ATTACKER = textwrap.dedent(
    """
    import json, secrets, sys, time
    import numpy as np, zenoh
    from mmteleop.channel.clock_sync import Ping
    from mmteleop.channel.codec import encode
    from mmteleop.channel.message import Message
    from mmteleop.channel.receiver_guard import Bye, Hello
    from mmteleop.channel.zenoh import zenoh_config
    from mmteleop.control.messages import MasterCommand

    endpoint, robot, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
    p = f"mmteleop/{robot}"
    rng = np.random.default_rng(13)
    tag = lambda: secrets.token_bytes(16)  # a guessed tag
    seen, answers = [], []
    zs = zenoh.open(zenoh_config(connect=(endpoint,)))
    zs.declare_subscriber(f"{p}/**", lambda s: seen.append((str(s.key_expr), s.payload.to_bytes())))
    time.sleep(1.5)  # record what the slave publishes
    holders = {k.rsplit("/", 1)[-1] for k, _ in seen if "/pong/" in k or "/control/reply/" in k}
    holder = int(sorted(holders)[0], 16) if holders else 1
    me = secrets.randbits(63) | 1
    for key in (f"{p}/control/reply/{me:016x}", f"{p}/pong/{me:016x}"):
        zs.declare_subscriber(key, lambda s: answers.append(str(s.key_expr)))
    inbound = ("cmd", "control/hello", "ping/master", "pong/slave")
    sent = {}
    def put(kind, key, data):
        zs.put(f"{p}/{key}", data, congestion_control=zenoh.CongestionControl.BLOCK)
        sent[kind] = sent.get(kind, 0) + 1
    recorded = list(seen)
    for i in range(rounds):
        now = time.monotonic()
        cmd = MasterCommand(np.array([0.15, 0, 0, 0, 0, 0.5]), True, holder)
        put("command", "cmd", encode(Message(2**40 + i, now, cmd)) + tag())
        put("bye", "control/hello", encode(Message(i, now, Bye(holder))) + tag())
        put("hello", "control/hello", encode(Message(i, now, Hello(me, "mallory", i + 1))) + tag())
        put("ping", "ping/master", encode(Message(i + 1, now, Ping(me))) + tag())
        for key in inbound:
            put("junk", key, rng.bytes(int(rng.integers(1, 6000))))
        # replays: into the slave's keys, and onto the keys they came from
        for key, data in recorded[i % max(len(recorded), 1) :][:2]:
            put("replay", inbound[i % 4], data)
            put("echo", key.split("/", 2)[2], data)  # keys the slave does not read
        time.sleep(0.002)
    time.sleep(1.0)
    zs.close()
    print(json.dumps({"sent": sent, "answers": answers, "recorded": len(recorded), "holder": holder}))
    """
)


def test_a_third_process_forges_replays_and_floods_but_the_real_master_keeps_the_robot(
    tmp_path: Path, procs: Procs
) -> None:
    assert main(["keys", "new", str(tmp_path / "k")]) == 0
    ep, robot = f"tcp/127.0.0.1:{free_port()}", f"atk{os.getpid()}"
    common = ["--endpoint", ep, "--robot", robot, "--key-file", str(tmp_path / "k" / "secret.key")]
    slave = procs.start(
        "-m", "mmteleop", "slave", *common, "--log", str(tmp_path / "s.npz"),
        "--stats", str(tmp_path / "s.json"), "--ready-file", str(tmp_path / "s.rdy"),
    )  # fmt: skip
    wait_file(tmp_path / "s.rdy", slave)
    # The real master holds the pen still, clutch pressed: whatever moves the robot is forged.
    master = procs.start(
        "-m", "mmteleop", "master", *common, "--device", "scripted", "--name", "alice",
        "--set", "device.input=still", "--duration", "9", "--stats", str(tmp_path / "m.json"),
        "--ready-file", str(tmp_path / "m.rdy"),
    )  # fmt: skip
    wait_file(tmp_path / "m.rdy", master)
    attacker = procs.start("-c", ATTACKER, ep, robot, "400")
    out, err = attacker.communicate(timeout=60)
    assert attacker.returncode == 0, err
    atk = json.loads(out.strip().splitlines()[-1])
    _, m_err = master.communicate(timeout=60)
    assert master.returncode == 0, m_err
    s_err = stop(slave)
    s, m = (json.loads((tmp_path / f).read_text()) for f in ("s.json", "m.json"))

    # The attacker learnt nothing: no challenge, no refusal, no pong, ever.
    assert atk["answers"] == [] and atk["recorded"] > 0
    # Every forgery was dropped and counted; nothing else was (the real traffic is clean).
    sent = sum(v for k, v in atk["sent"].items() if k != "echo")
    dropped = s["commands"]["dropped"]
    assert sum(dropped.values()) == sent, (dropped, atk["sent"])
    assert dropped["auth"] >= atk["sent"]["command"] + atk["sent"]["bye"] + atk["sent"]["hello"]
    # The statistics count authenticated traffic only: the seq of 2**40 left no trace.
    assert s["commands"]["missing"] == 0 and s["commands"]["accepted"] > 3000
    # The real master kept the robot throughout: one grant, never refused, never held
    # after its commands began to flow, and it finished normally.
    assert s["masters"] == {"grants": 1, "refused": 0}
    log = dict(np.load(tmp_path / "s.npz"))
    applied = np.nonzero(log["watchdog"] == 0)[0]
    assert log["watchdog"][applied[0] : applied[-1]].mean() < 0.01  # (a loaded machine may stall a tick)
    assert "lost: lost the master" not in s_err
    # The robot never moved: the only commands applied were the still pen's.
    assert np.abs(log["u_cmd"]).max() < 1e-6
    assert np.abs(log["ee_pos"] - log["ee_pos"][0]).max() < 1e-4
    # The real master was told, in its status and on its console.
    assert m["slave_notices"]["count"] >= 1 and "auth" in m["slave_notices"]["last"][-1]
    assert "notice: the slave says: dropped" in m_err
    assert sum(m["feedback"]["dropped"].values()) == 0
    # The slave's console said it too, and its MCAP events log records the same lines.
    assert "connected: master 'alice' connected" in s_err and "dropped: dropped" in s_err
    events = read_events(tmp_path / "s.events.mcap")
    assert [k for k, _ in events][0] == "connected"
    assert {"dropped", "release", "bye"} <= {k for k, _ in events}
    assert all(f"{k}: {text}" in s_err for k, text in events)


def read_events(path: Path) -> list[tuple[str, str]]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m.function, m.msg) for _, _, _, m in reader.iter_decoded_messages()]


# ---------------------------------------------------------------- memory under junk

MIB = 1 << 20
#: What the junk may add to the slave's peak RSS [bytes]: the ring (1000 arrivals of at
#: most 64 KiB, Zenoh's reassembly limit) and the transport's buffers, with room to spare;
#: the issue's 400 junk messages of 1 MiB added 476 MB.
RSS_BOUND = 150 * MIB

FLOOD = textwrap.dedent(
    """
    import sys, zenoh
    from mmteleop.channel.zenoh import zenoh_config
    endpoint, robot, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    zs = zenoh.open(zenoh_config(connect=(endpoint,)))
    big, mid = bytes(1 << 20), bytes(60_000)
    keys = ("cmd", "control/hello", "ping/master", "pong/slave")
    for i in range(n):
        zs.put(f"mmteleop/{robot}/{keys[i % 4]}", big, congestion_control=zenoh.CongestionControl.BLOCK)
        if i % 5 == 0:  # below Zenoh's limit: these reach the slave, which drops them unread
            zs.put(f"mmteleop/{robot}/cmd", mid, congestion_control=zenoh.CongestionControl.BLOCK)
    zs.close()
    print(n)
    """
)


def rss(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    raise AssertionError(field)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_slave_memory_stays_bounded_under_junk_before_and_after_a_master_connects(
    tmp_path: Path, procs: Procs
) -> None:
    ep, robot = f"tcp/127.0.0.1:{free_port()}", f"mem{os.getpid()}"
    common = ["--endpoint", ep, "--robot", robot]
    slave = procs.start(
        "-m", "mmteleop", "slave", *common, "--stats", str(tmp_path / "s.json"),
        "--ready-file", str(tmp_path / "s.rdy"),
    )  # fmt: skip
    wait_file(tmp_path / "s.rdy", slave)
    time.sleep(1.0)
    base = rss(slave.pid, "VmRSS")
    flood = procs.start("-c", FLOOD, ep, robot, "10000")  # before any master
    assert flood.communicate(timeout=300)[0].strip() == "10000"
    before = rss(slave.pid, "VmHWM")
    master = procs.start(
        "-m", "mmteleop", "master", *common, "--device", "scripted", "--duration", "30",
        "--ready-file", str(tmp_path / "m.rdy"), "--stats", str(tmp_path / "m.json"),
    )  # fmt: skip
    wait_file(tmp_path / "m.rdy", master)
    flood = procs.start("-c", FLOOD, ep, robot, "10000")  # while it drives
    assert flood.communicate(timeout=300)[0].strip() == "10000"
    after = rss(slave.pid, "VmHWM")
    master.send_signal(signal.SIGINT)
    _, m_err = master.communicate(timeout=30)
    assert master.returncode == 0, m_err
    stop(slave)
    s = json.loads((tmp_path / "s.json").read_text())
    print(f"slave RSS {base / MIB:.0f} MiB at rest; peak {before / MIB:.0f} / {after / MIB:.0f} MiB")
    assert before - base < RSS_BOUND and after - base < RSS_BOUND, (base, before, after)
    assert s["masters"]["grants"] == 1 and s["commands"]["accepted"] > 0
    assert s["commands"]["dropped"]["oversize"] > 0  # the 60 kB ones, read and dropped
