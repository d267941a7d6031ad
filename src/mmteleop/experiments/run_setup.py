"""What a reader needs to know of a run's setup, read from its ``config.toml`` tables.

One reading for the report, the verdict's loop model and the run's verdict line, so
that defaults for a missing key come from one place (:class:`RunConfig`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def table(cfg: Mapping[str, Any], key: str) -> dict[str, Any]:
    """``cfg[key]`` as a dict ({} when absent or not a table)."""
    v = cfg.get(key, {})
    return dict(v) if isinstance(v, Mapping) else {}


def run_setup(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """What a reader needs to know of a run's setup: method, gains, delay, plant.

    Taken from the run's ``config.toml``; a key it lacks has the default of
    :class:`~mmteleop.runtime.config.RunConfig` (which is what the run used, since a
    saved configuration leaves nothing out). Delay and jitter are those of the impaired
    path(s): ``delay_mode`` says whether only feedback (thesis) or both directions.
    """
    from mmteleop.runtime.config import RunConfig

    d = RunConfig()
    master, slave, plant = table(cfg, "master"), table(cfg, "slave"), table(cfg, "plant")
    link = table(cfg, "link")
    ch = dict(link.get("channel", {})) if isinstance(link.get("channel"), Mapping) else {}
    device = table(cfg, "device")
    setup: dict[str, Any] = {
        "method": slave.get("method", d.slave.method),
        "allow_base_motion": slave.get("allow_base_motion", d.slave.allow_base_motion),
        "k1": master.get("k1", d.master.k1),
        "k3": master.get("k3", d.master.k3),
        "k4": master.get("k4", d.master.k4),
        "frame": master.get("frame", d.master.frame),
        "delay": ch.get("delay", d.link.channel.delay),
        "jitter": ch.get("jitter", d.link.channel.jitter),
        "loss": ch.get("loss", d.link.channel.loss),
        "policy": ch.get("policy", d.link.channel.policy),
        "delay_mode": link.get("mode", d.link.mode),
        "plant": plant.get("kind", d.plant.kind),
        "device": device.get("kind", d.device.kind),
        "duration": cfg.get("duration", d.duration),
    }
    if setup["device"] == "operator":
        setup["operator"] = device.get("operator", d.device.operator)
        setup["seed"] = device.get("seed", d.device.seed)
    return setup
