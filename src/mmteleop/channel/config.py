"""Configuration of an in-process delay line and of the pair of them a run uses."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from mmteleop.configtools import require

Policy = Literal["thesis", "ordered"]
DelayMode = Literal["feedback", "both"]
Passivity = Literal["off", "observe", "tdpa"]


@dataclass(frozen=True)
class ChannelConfig:
    """One direction of the link between master and slave.

    Attributes:
        delay: Constant part of the delay [s]. The thesis cases use 0, 1 and 0.5 s
            (docs/thesis.md, reading 8).
        jitter: Width of the uniform random part [s]: each delay is
            ``delay + U(0, jitter)``; case 3 of the thesis uses 0.5 s.
        loss: Probability that a message is lost, in ``[0, 1)``.
        duplicate: Probability that a message arrives twice (the copy with its own
            delay), in ``[0, 1]``.
        policy: ``"thesis"``: the receiver looks the newest message sent at or before
            ``t - T`` up, ``T`` redrawn at every look-up, as the thesis' tf look-up does
            (docs/thesis.md, reading 11), so what it uses can go back in time. ``"ordered"``:
            the delay of each message is drawn when it is sent; the newest sequence number
            that has arrived wins and older arrivals are dropped (DESIGN.md, "Time").
        seed: Seed of the line's random generator: the same seed gives the same run.
    """

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    policy: Policy = "thesis"
    seed: int = 0

    def validate(self) -> None:
        """Range checks.

        Raises:
            ConfigError: A negative delay or jitter, or a probability out of range.
        """
        require(self.delay >= 0.0, "delay", f"expected a delay >= 0 s, got {self.delay!r}")
        require(self.jitter >= 0.0, "jitter", f"expected a jitter >= 0 s, got {self.jitter!r}")
        require(0.0 <= self.loss < 1.0, "loss", f"expected a probability in [0, 1), got {self.loss!r}")
        require(
            0.0 <= self.duplicate <= 1.0,
            "duplicate",
            f"expected a probability in [0, 1], got {self.duplicate!r}",
        )
        require(
            self.policy in ("thesis", "ordered"),
            "policy",
            f"expected one of ['thesis', 'ordered'], got {self.policy!r}",
        )

    @property
    def max_delay(self) -> float:
        """The largest delay a message can have [s]: ``delay + jitter``."""
        return self.delay + self.jitter


@dataclass(frozen=True)
class LinkConfig:
    """Both directions: where the delay sits and how it behaves.

    Attributes:
        mode: ``"feedback"``: the delay, loss and duplication of ``channel`` sit on the
            backward (slave to master) path only, the forward path is ideal, as in the
            thesis (docs/thesis.md, reading 11). ``"both"``: both paths get ``channel``, each
            with its own random stream.
        channel: The impaired path(s).
        delay_steps: ``[[t, delay], ...]``: from run time ``t`` [s] on, the delayed
            path(s) have this constant part of the delay [s] (the run retunes its lines
            at those times); times increasing.
        passivity: ``"tdpa"``: the time-domain passivity layer watches the energy at
            both ends of the link and damps what the link would create
            (:mod:`mmteleop.control.passivity`, docs/delay.md); ``"observe"``: it only
            watches (energies logged, nothing damped); ``"off"``: no layer.
    """

    mode: DelayMode = "feedback"
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    delay_steps: tuple[tuple[float, float], ...] = ()
    passivity: Passivity = "off"

    def validate(self) -> None:
        """Range checks.

        Raises:
            ConfigError: An unknown mode, or a bad channel (through its own checks).
        """
        require(
            self.mode in ("feedback", "both"),
            "mode",
            f"expected one of ['feedback', 'both'], got {self.mode!r}",
        )
        require(
            self.passivity in ("off", "observe", "tdpa"),
            "passivity",
            f"expected one of ['off', 'observe', 'tdpa'], got {self.passivity!r}",
        )
        self.channel.validate()
        times = [t for t, _ in self.delay_steps]
        require(
            all(t >= 0.0 and d >= 0.0 for t, d in self.delay_steps) and times == sorted(set(times)),
            "delay_steps",
            f"expected [[t, delay], ...] with times >= 0 s increasing and delays >= 0 s, "
            f"got {[list(x) for x in self.delay_steps]}",
        )

    def forward(self) -> ChannelConfig:
        """Return the configuration of the master-to-slave path."""
        if self.mode == "feedback":
            return ChannelConfig(policy=self.channel.policy, seed=self.channel.seed)
        return self.channel

    def backward(self) -> ChannelConfig:
        """Return the configuration of the slave-to-master path (a seed of its own)."""
        return replace(self.channel, seed=self.channel.seed + 1)
