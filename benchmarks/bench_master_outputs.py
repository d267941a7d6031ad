"""CPU cost of the live master's step with the passivity layer and the predictor.

``MasterProcess._step``: ``MasterController.step`` alone (all off), or between the
compiled ``runtime/tick.py`` ``master_before_step`` and ``master_outputs`` (predictor,
master port, command row),
on a fixed feedback, device read included; best of 5 x 5000 ticks, CPU time.

    ./py benchmarks/bench_master_outputs.py
"""

from __future__ import annotations

import time

from mmteleop.channel.message import Delivery, Message
from mmteleop.control.messages import SlaveFeedback
from mmteleop.kinematics import MobileManipulator
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.live_master import MasterProcess, open_device
from mmteleop.runtime.realtime import live_link_config

SETUPS = {
    "off": [],
    "tdpa": ["link.passivity=tdpa"],
    "predictor 10 ms": ["master.predict_period=0.01"],
    "tdpa + predictor": ["link.passivity=tdpa", "master.predict_period=0.01"],
}


def main(n: int = 5000, repeat: int = 5) -> None:
    mm = MobileManipulator.default()
    fb = SlaveFeedback(mm.q_home, mm.fk(mm.q_home, "ee"), False, 0.02, 0.0)
    delivery = Delivery(Message(0, 0.0, fb), 0.5)
    for name, sets in SETUPS.items():
        config = run_config_from_dict({}, sets)
        proc = MasterProcess(config, live_link_config(config, "master"), open_device("scripted", config))
        best = float("inf")
        for r in range(repeat):
            c0 = time.process_time()
            for k in range(n):
                t = 1.0 + (r * n + k) * 0.001
                out = proc._step(t, proc.device.read(t), delivery)
            best = min(best, (time.process_time() - c0) / n)
        print(f"{name:>18}: {1e6 * best:.1f} us CPU per master tick ({out.status})")


if __name__ == "__main__":
    main()
