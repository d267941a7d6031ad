"""The configuration of a teleoperation run: every gain and option in one validated value.

A run's TOML has one table per part (``[master]``, ``[slave]``, ``[plant]``, ``[link]``,
``[device]``, ``[rates]``, ``[watchdog]``) plus a few top-level keys; each table is the
frozen config dataclass of its layer, so the defaults and their reasons are documented
where the code that uses them lives. :func:`load_run_config` reads a file or a table,
applies ``--set key=value`` overrides, and refuses unknown keys, wrong types, negative
delays and rates that are not whole multiples of the physics step. :func:`preflight`
refuses, before anything is allocated, a run that cannot fit in memory or in which the
master could never see the robot respond.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import tomli_w

from mmteleop.channel import LinkConfig
from mmteleop.configtools import apply_override, from_dict, require, to_dict
from mmteleop.control.master import MasterConfig
from mmteleop.control.slave import SlaveConfig
from mmteleop.errors import ConfigError
from mmteleop.sim import PlantConfig

MSG_MULTIPLE = "must be a whole multiple of rates.physics_dt = {dt} s, got {value} s"
MSG_NAME = "expected one folder name (no '/', '\\', '..', leading '.' or control characters), got {value!r}"
MSG_MEMORY = (
    "the run would need about {total} of memory ({need} for {what}), more than {pct:.0%} of the "
    "{avail} available{share}; expected a smaller {key}"
)
MSG_NO_RESPONSE = (
    "a round-trip delay of {rt:g} s is not shorter than the run (duration = {duration:g} s): "
    "the master would never see the robot respond; expected a delay below {limit:g} s"
)
#: Share of the available memory a run (or all of a suite's parallel runs) may take.
MEMORY_FRACTION = 0.5
#: Copies of the recorder's store alive at the peak: the store itself, its trimmed copy
#: (Recorder.arrays), and the working copies of saving, the MCAP log and the analysis.
RECORDER_COPIES = 4


@dataclass(frozen=True)
class RatesConfig:
    """Loop periods [s]; each a whole multiple of the physics step.

    Attributes:
        physics_dt: Physics step [s] (1 ms: the thesis' simulator and the Omni's servo).
        master_period: Master controller period [s] (1 kHz, the haptic rate).
        slave_period: Slave controller period [s] (1 kHz by default; DESIGN.md allows
            100 Hz - 1 kHz).
        log_period: Period [s] of the recorded time series.
    """

    physics_dt: float = 0.001
    master_period: float = 0.001
    slave_period: float = 0.001
    log_period: float = 0.001

    def validate(self) -> None:
        """Refuse non-positive periods and periods that are not multiples of the step."""
        require(self.physics_dt > 0, "physics_dt", f"must be positive, got {self.physics_dt} s")
        for name in ("master_period", "slave_period", "log_period"):
            value = getattr(self, name)
            require(value > 0, name, f"must be positive, got {value} s")
            ratio = value / self.physics_dt
            require(
                abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1,
                name,
                MSG_MULTIPLE.format(dt=self.physics_dt, value=value),
            )

    def ticks(self, period: float) -> int:
        """Physics steps per ``period``."""
        return int(round(period / self.physics_dt))


@dataclass(frozen=True)
class DeviceConfig:
    """The master device of a headless run.

    Attributes:
        kind: ``"scripted"`` plays ``input``; ``"operator"`` is the simulated operator
            of case 7 (:mod:`mmteleop.devices.operator`) aiming at the top of
            ``scene.cylinder``. Live runs choose ``web`` or ``omni`` on the command line.
        input: ``"fixed_base"`` / ``"moving_base"``: the thesis' predefined inputs of
            section 7.3.1 / 7.3.2; ``"still"``: the pen does not move; ``"random"``: the
            fault campaign's operator drawn from ``seed`` (devices/random_input.py).
        clutch_from: Time [s] the scripted operator presses the clutch (held after).
        operator: Which of the three simulated operators (1, 2: new; 3: practised).
        seed: Seed of the simulated operator's motor noise or of the random input.
        end_after_done: Simulated operator: a headless run ends this long [s] (of run
            time) after the operator says it is done, so that a run of the thesis'
            placement does not idle to the end of a duration sized for the farthest
            one. 10 s watches the robot at rest long enough for the completion check
            and the verdict's tail (docs/case7.md); ``inf`` runs the full duration.
    """

    kind: Literal["scripted", "operator"] = "scripted"
    input: Literal["fixed_base", "moving_base", "still", "random"] = "fixed_base"
    clutch_from: float = 0.0
    operator: int = 1
    seed: int = 0
    end_after_done: float = 10.0

    def validate(self) -> None:
        """Refuse a negative clutch time and an unknown operator."""
        require(self.clutch_from >= 0, "clutch_from", f"must be >= 0 s, got {self.clutch_from}")
        require(self.operator in (1, 2, 3), "operator", f"expected 1, 2 or 3, got {self.operator}")
        require(
            self.end_after_done > 0,
            "end_after_done",
            f"must be > 0 s (inf: never), got {self.end_after_done}",
        )


@dataclass(frozen=True)
class SceneConfig:
    """What stands around the robot (world frame).

    Attributes:
        cylinder: ``[x, y, radius]`` [m] of the case-7 target cylinder on the floor;
            empty for none.
        cylinder_height: Height [m] of its top above the base frame.
        clearance: How far above the top [m] the end-effector is to stop.
    """

    cylinder: tuple[float, ...] = ()
    cylinder_height: float = 0.45
    clearance: float = 0.05

    def validate(self) -> None:
        """Refuse a malformed cylinder."""
        require(
            len(self.cylinder) in (0, 3) and (not self.cylinder or self.cylinder[2] > 0),
            "cylinder",
            f"expected [x, y, radius] in m with radius > 0, got {list(self.cylinder)}",
        )

    def target(self) -> tuple[float, float, float]:
        """The end-effector goal above the cylinder's top [m], world frame."""
        x, y, _ = self.cylinder
        return (x, y, self.cylinder_height + self.clearance)


@dataclass(frozen=True)
class WatchdogConfig:
    """The slave's command watchdog (DESIGN.md, "Failure").

    Attributes:
        timeout: No new forward message for this long [s] -> zero velocity.
        max_age: A command older than this [s] is stale -> zero velocity. ``None``:
            ``link delay + jitter + timeout`` when the forward path is delayed, else
            ``timeout``, so that the configured delay itself never trips it.
    """

    timeout: float = 0.1
    max_age: float | None = None

    def validate(self) -> None:
        """Refuse non-positive limits."""
        require(self.timeout > 0, "timeout", f"must be positive, got {self.timeout} s")
        require(
            self.max_age is None or self.max_age > 0,
            "max_age",
            f"must be positive, got {self.max_age} s",
        )


@dataclass(frozen=True)
class RunConfig:
    """Everything a headless teleoperation run needs.

    Attributes:
        name: A label for the run (a case name, or free text).
        duration: Simulated time [s].
        robot_model: Path of a robot TOML; empty for the packaged Seekur Jr + LWA3.
        q0: Start configuration (10,); empty for the model's home pose.
        rates, master, slave, plant, link, device, watchdog, scene: The parts.
    """

    name: str = "run"
    duration: float = 18.0
    robot_model: str = ""
    q0: tuple[float, ...] = ()
    rates: RatesConfig = field(default_factory=RatesConfig)
    master: MasterConfig = field(default_factory=MasterConfig)
    slave: SlaveConfig = field(default_factory=SlaveConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    device: DeviceConfig = field(default_factory=DeviceConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)

    def validate(self) -> None:
        """Cross-part checks: a folder-safe name, duration, q0 length, one ee frame, the steps."""
        require(
            self.name not in ("", ".", "..")
            and not self.name.startswith(".")
            and not any(c in "/\\" or not c.isprintable() for c in self.name),
            "name",
            MSG_NAME.format(value=self.name),
        )
        require(self.duration > 0, "duration", f"must be positive, got {self.duration} s")
        require(len(self.q0) in (0, 10), "q0", f"expected 10 values or none, got {len(self.q0)}")
        require(
            self.device.kind != "operator" or len(self.scene.cylinder) == 3,
            "scene.cylinder",
            "device.kind = 'operator' needs a target: set scene.cylinder = [x, y, radius]",
        )
        require(
            self.master.ee_frame == self.slave.ee_frame,
            "slave.ee_frame",
            f"must equal master.ee_frame = {self.master.ee_frame!r}, got {self.slave.ee_frame!r}",
        )
        ratio = self.master.predict_period / self.rates.master_period
        require(
            abs(ratio - round(ratio)) < 1e-9,
            "master.predict_period",
            f"must be 0 or a whole multiple of rates.master_period = {self.rates.master_period} s, "
            f"got {self.master.predict_period} s",
        )
        require(
            abs(self.plant.dt - self.rates.physics_dt) < 1e-12,
            "plant.dt",
            f"must equal rates.physics_dt = {self.rates.physics_dt} s, got {self.plant.dt} s",
        )

    def max_command_age(self) -> float:
        """The watchdog's stale-command limit [s] (see :class:`WatchdogConfig`)."""
        if self.watchdog.max_age is not None:
            return self.watchdog.max_age
        fwd = self.link.forward()
        return fwd.delay + fwd.jitter + self.watchdog.timeout


def memory_needs(config: RunConfig) -> dict[str, int]:
    """Bytes a headless run of ``config`` allocates for what scales with it, by the key that sets it.

    ``duration`` (over ``rates.log_period``): the recorder's rows, :data:`RECORDER_COPIES`
    times; ``link.channel.delay`` or ``link.channel.jitter`` (whichever is the larger
    part of the largest delay): the two delay lines' rings, sized as the compiled loop
    sizes them (:func:`mmteleop.channel._line_kernel.capacity`).
    """
    from mmteleop.channel._line_kernel import capacity
    from mmteleop.runtime.recorder import ROW_WIDTH
    from mmteleop.runtime.tick import BW_WIDTH, FW_WIDTH

    r = config.rates
    rows = int(round(config.duration / r.physics_dt)) // r.ticks(r.log_period) + 1
    between = max(r.ticks(r.master_period), r.ticks(r.slave_period))
    line = 0
    for c, width in ((config.link.forward(), FW_WIDTH), (config.link.backward(), BW_WIDTH)):
        # per slot: time, sequence, payload row, used flag; the arrival heap has two per slot
        # (the ring is a power of two of at least 64 slots, as DelayLine.reserve makes it)
        slots = 1 << max(6, (capacity(c.max_delay, r.physics_dt, between) - 1).bit_length())
        line += slots * (8 + 8 + 8 * width + 1 + 2 * 3 * 8)
    ch = config.link.channel
    return {
        "duration": RECORDER_COPIES * rows * ROW_WIDTH * 8,
        "link.channel.jitter" if ch.jitter > ch.delay else "link.channel.delay": line,
    }


def available_memory() -> int:
    """Bytes of memory available to a new allocation (``MemAvailable`` of /proc/meminfo)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def _gb(n: float) -> str:
    return f"{n / 1e9:.3g} GB"


def preflight(config: RunConfig, share: int = 1, available: int | None = None) -> None:
    """Refuse a run that cannot work, before anything is allocated or written.

    Args:
        config: A validated configuration.
        share: Runs that will run side by side; each may take 1/share of the budget.
        available: Bytes available (default: :func:`available_memory`).

    Raises:
        ConfigError: The round-trip delay (forward + feedback, constant parts) is at least
            the duration, so no response could ever reach the master; or the run needs
            more than :data:`MEMORY_FRACTION` of the available memory (the message names
            the key that makes it big).
    """
    rt = config.link.forward().delay + config.link.backward().delay
    if rt >= config.duration:
        paths = 2 if config.link.mode == "both" else 1
        limit = config.duration / paths
        raise ConfigError(
            "link.channel.delay", MSG_NO_RESPONSE.format(rt=rt, duration=config.duration, limit=limit)
        )
    needs = memory_needs(config)
    avail = available_memory() if available is None else available
    budget = MEMORY_FRACTION * avail / share
    if sum(needs.values()) > budget:
        key = max(needs, key=lambda k: needs[k])
        what = "its record" if key == "duration" else "its delay lines"
        raise ConfigError(
            key,
            MSG_MEMORY.format(
                what=what,
                need=_gb(needs[key]),
                total=_gb(sum(needs.values())),
                pct=MEMORY_FRACTION,
                avail=_gb(avail),
                share=f" shared by {share} parallel runs" if share > 1 else "",
                key=key,
            ),
        )


def run_config_from_dict(data: dict[str, Any], overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """Build a :class:`RunConfig` from nested tables plus ``key=value`` overrides.

    The physics step is shared: ``rates.physics_dt`` sets ``plant.dt`` unless the plant
    table sets it explicitly.

    Raises:
        ConfigError: Unknown key, wrong type, or an out-of-range value.
    """
    import copy

    tables = copy.deepcopy(data)
    for assignment in overrides:
        apply_override(tables, assignment)
    rates = tables.get("rates", {})
    if isinstance(rates, dict) and "physics_dt" in rates:
        plant = tables.setdefault("plant", {})
        if isinstance(plant, dict):
            plant.setdefault("dt", rates["physics_dt"])
    return from_dict(RunConfig, tables)


def load_run_config(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """Read a run configuration TOML and apply overrides.

    Raises:
        ConfigError: The file is missing, not TOML, or invalid.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError("<file>", f"no configuration file at '{p}'") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("<file>", f"'{p}' is not valid TOML: {e}") from None
    return run_config_from_dict(data, overrides)


def dump_run_config(config: RunConfig) -> str:
    """The TOML text of ``config``, complete: every default written out."""
    return tomli_w.dumps(to_dict(config))
