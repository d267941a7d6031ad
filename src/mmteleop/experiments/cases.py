"""The thesis' test cases of section 7.2/7.3 as data (Table 7.1 and the gains of 7.3).

Each case is a set of overrides of the default :class:`~mmteleop.runtime.config.RunConfig`
tables, so a case is visible as plain TOML (``mmteleop run case2 --set link.policy=ordered``
changes one thing). Delays follow docs/thesis.md, reading 8: cases 2 and 5 run with the 1 s
constant delay of section 7.3 (section 7.2 lists 0.5 s, but the results and the gains
k3 = 0.5, k4 = 0.75 belong to 1 s).
"""

from __future__ import annotations

import copy
from typing import Any

from mmteleop.errors import ConfigError

#: Length [s] of the predefined-input cases. The thesis ran 18 s (fixed base) and 22 s
#: (moving base) with the input stopping at 12 s; the runs go on to 30 s, a rest tail of
#: 18 s, so the stability verdict sees several periods of a delayed loop's oscillation
#: (4 T = 4 s at the boundary with T = 1 s) after the input stops (docs/metrics.md,
#: "Stability verdict"). The first 18 / 22 s are the thesis' runs unchanged.
REST_DURATION = 30.0

#: Gains of section 7.3: without delay k3 = 2, k4 = 3; with up to 1 s delay 0.5, 0.75.
_FAST = {"k3": 2.0, "k4": 3.0}
_SLOW = {"k3": 0.5, "k4": 0.75}

CASES: dict[str, dict[str, Any]] = {
    "case1": {
        "description": "no delay, fixed base (7.3.1 case 1, Fig. 7.1)",
        "duration": REST_DURATION,
        "master": _FAST,
        "slave": {"allow_base_motion": False},
        "device": {"input": "fixed_base"},
        "link": {"channel": {"delay": 0.0, "jitter": 0.0}},
    },
    "case2": {
        "description": "1 s constant delay, fixed base (7.3.1 case 2, Fig. 7.2)",
        "duration": REST_DURATION,
        "master": _SLOW,
        "slave": {"allow_base_motion": False},
        "device": {"input": "fixed_base"},
        "link": {"channel": {"delay": 1.0, "jitter": 0.0}},
    },
    "case3": {
        "description": "0.5 s + U(0, 0.5) s delay, fixed base (7.3.1 case 3, Fig. 7.3)",
        "duration": REST_DURATION,
        "master": _SLOW,
        "slave": {"allow_base_motion": False},
        "device": {"input": "fixed_base"},
        "link": {"channel": {"delay": 0.5, "jitter": 0.5}},
    },
    "case4": {
        "description": "no delay, movable base (7.3.2 case 4, Fig. 7.4-7.5)",
        "duration": REST_DURATION,
        "master": _FAST,
        "slave": {"allow_base_motion": True},
        "device": {"input": "moving_base"},
        "link": {"channel": {"delay": 0.0, "jitter": 0.0}},
    },
    "case5": {
        "description": "1 s constant delay, movable base (7.3.2 case 5, Fig. 7.6-7.7)",
        "duration": REST_DURATION,
        "master": _SLOW,
        "slave": {"allow_base_motion": True},
        "device": {"input": "moving_base"},
        "link": {"channel": {"delay": 1.0, "jitter": 0.0}},
    },
    "case6": {
        "description": "0.5 s + U(0, 0.5) s delay, movable base (7.3.2 case 6, Fig. 7.8-7.9)",
        "duration": REST_DURATION,
        "master": _SLOW,
        "slave": {"allow_base_motion": True},
        "device": {"input": "moving_base"},
        "link": {"channel": {"delay": 0.5, "jitter": 0.5}},
    },
}

#: Case 7 (section 7.3.3): the cylinder stands diagonally in front of the robot, 1.9 m
#: ahead and 1.1 m to the left of the base centre (2.2 m from it), 0.45 m tall: out of
#: the arm's reach (about 1.25 m from the base centre), so the base has to move.
CYLINDER = (1.9, 1.1, 0.1)

#: Other placements [x, y] [m] (world = start base frame) the operators are checked on,
#: 1.5-2.8 m from the base centre: ahead-right, to the left, to the right, behind on the
#: left and behind on the right (docs/case7.md). The operator model is not tuned to any.
CYLINDER_PLACEMENTS: dict[str, tuple[float, float]] = {
    "thesis": (CYLINDER[0], CYLINDER[1]),
    "ahead-right": (2.4, -1.2),
    "left": (0.0, 2.0),
    "right": (0.3, -1.8),
    "behind-left": (-1.2, 1.2),
    "behind-right": (-1.1, -1.3),
}

#: Case-7 run length [s]. The thesis' operators took 18-25 s at its placement; ours take
#: about 20-30 s there, but waiting for the delayed view to show the robot at rest before
#: "done" and reaching placements up to 2.8 m away in any direction (up to 3.7 m of
#: end-effector travel behind the robot, through a 120 mm pen axis at k1 = 5) takes a
#: new operator up to about 100 s (docs/case7.md), so the run leaves room for that.
CASE7_DURATION = 120.0

for _i in (1, 2, 3):
    CASES[f"case7_op{_i}"] = {
        "description": f"simulated operator {_i} to the top of a cylinder, 0.5 s + U(0, 0.5) s "
        "delay, movable base (7.3.3, Figs. 7.11-7.12)",
        "duration": CASE7_DURATION,
        "master": _SLOW,
        "slave": {"allow_base_motion": True},
        "device": {"kind": "operator", "operator": _i, "seed": _i},
        "link": {"channel": {"delay": 0.5, "jitter": 0.5}},
        "scene": {"cylinder": list(CYLINDER), "cylinder_height": 0.45},
    }


def case_names() -> list[str]:
    """Names of the predefined-input cases."""
    return list(CASES)


def case_tables(name: str) -> dict[str, Any]:
    """The configuration tables of case ``name`` (a deep copy, ``name`` filled in).

    Raises:
        ConfigError: Unknown case; the message lists the known ones.
    """
    if name not in CASES:
        raise ConfigError("case", f"unknown case {name!r}; known cases: {', '.join(CASES)}")
    tables = copy.deepcopy(CASES[name])
    tables.pop("description")
    tables["name"] = name
    return tables
