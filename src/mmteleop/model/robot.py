"""Load and validate the robot description (``robot.toml``).

Nothing else in mmteleop knows a link length: every layer gets its numbers from the
:class:`RobotModel` returned by :func:`load_robot`. The loader checks every field and
names the bad one (``ModelError.field``) with the expected form.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.errors import ModelError

JOINT_TYPES = ("fixed", "prismatic", "revolute")

#: Message templates (tests match them word for word).
MSG_MISSING = "is missing; expected {expected}"
MSG_NOT_NUMBER = "expected {expected}, got {value!r}"
MSG_NEGATIVE = "must be positive, got {value!r}"
MSG_LENGTH = "expected {n} entries, got {m}"


@dataclass(frozen=True)
class DHRow:
    """One row of a standard DH table, ``A = Rz(theta) Tz(d) Tx(a) Rx(alpha)`` (3.4).

    For a prismatic row the joint variable adds to ``d``; for a revolute row to ``theta``.
    Lengths in [m], angles in [rad].
    """

    name: str
    type: str
    a: float
    alpha: float
    d: float
    theta: float


@dataclass(frozen=True)
class ArmParams:
    """Arm joint names, limits (7 each) and link shapes."""

    joints: tuple[str, ...]
    position_lower: np.ndarray  # [rad]
    position_upper: np.ndarray  # [rad]
    velocity_limit: np.ndarray  # [rad/s]
    acceleration_limit: np.ndarray  # [rad/s^2]
    effort_limit: np.ndarray  # [N m]
    link_mass: np.ndarray  # [kg]
    link_radius: np.ndarray  # [m]
    armature: np.ndarray  # reflected rotor inertia [kg m^2]
    damping: np.ndarray  # viscous joint friction [N m s/rad]


@dataclass(frozen=True)
class BaseParams:
    """Seekur Jr base treated as a unicycle."""

    velocity_limit: float  # |v| [m/s]
    angular_velocity_limit: float  # |omega| [rad/s]
    acceleration_limit: float  # [m/s^2]
    angular_acceleration_limit: float  # [rad/s^2]
    mass: float  # [kg]
    size: tuple[float, float, float]  # box [m]
    top_plate_height: float  # [m] above the base frame
    frame_height: float  # [m] base frame above the ground
    wheel_radius: float  # [m]
    wheelbase: float  # [m]
    track: float  # [m]


@dataclass(frozen=True)
class OmniParams:
    """Phantom Omni constants of thesis section 3.4.1 (lengths [m], angles [rad])."""

    L1: float
    L2: float
    A: float
    L3: float
    J2_0: float
    J3_0: float
    workspace: tuple[float, float, float]  # extent x, y, z [m]
    max_force: float  # [N]
    continuous_force: float  # [N]
    max_stiffness: float  # [N/m]
    servo_rate: float  # [Hz]

    @property
    def L4(self) -> float:
        """``L4 = L1 + A`` [m] (section 3.4.1)."""
        return self.L1 + self.A


@dataclass(frozen=True)
class EEParams:
    """The shared end-effector frame: a fixed rotation of a DH frame.

    Attributes:
        parent: Name of the DH frame it is fixed to (``"flange"`` or a row name).
        rpy: Fixed-axis roll, pitch, yaw [rad] of ``ee`` in ``parent``.
    """

    parent: str
    rpy: tuple[float, float, float]

    @property
    def R_parent_ee(self) -> np.ndarray:
        """Rotation (3, 3) of ee in its parent: ``Rz(yaw) Ry(pitch) Rx(roll)``."""
        r, p, y = self.rpy
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        return Rz @ Ry @ Rx


@dataclass(frozen=True)
class RobotModel:
    """Every number of the mobile manipulator and the master device.

    Attributes:
        name: Model name (used for the generated MJCF/URDF).
        dh: DH rows of thesis Table 3.1, in chain order; the first three joint rows are
            the base (x, y prismatic; yaw revolute), the next seven the arm.
        arm: Arm limits and link shapes.
        base: Base limits and body.
        q_home: Home configuration ``[x, y, phi, qa1..qa7]`` (10,).
        omni: Phantom Omni constants.
        ee: The shared end-effector frame.
    """

    name: str
    dh: tuple[DHRow, ...]
    arm: ArmParams
    base: BaseParams
    q_home: np.ndarray
    omni: OmniParams
    ee: EEParams

    @property
    def joint_rows(self) -> tuple[DHRow, ...]:
        """The DH rows that carry a joint variable, in the order of ``q``."""
        return tuple(r for r in self.dh if r.type != "fixed")

    @property
    def nq(self) -> int:
        """Number of generalized coordinates (10 for the Seekur Jr + LWA3)."""
        return len(self.joint_rows)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the generalized coordinates, in the order of ``q``."""
        return tuple(r.name for r in self.joint_rows)

    @property
    def q_lower(self) -> np.ndarray:
        """Lower bounds of ``q`` (10,): -inf for the base, the arm limits after."""
        return np.concatenate([np.full(3, -np.inf), self.arm.position_lower])

    @property
    def q_upper(self) -> np.ndarray:
        """Upper bounds of ``q`` (10,)."""
        return np.concatenate([np.full(3, np.inf), self.arm.position_upper])

    @property
    def u_limit(self) -> np.ndarray:
        """Velocity limits of ``u = [v, omega, qa_dot]`` (9,) [m/s, rad/s, rad/s]."""
        return np.concatenate(
            [[self.base.velocity_limit, self.base.angular_velocity_limit], self.arm.velocity_limit]
        )

    @property
    def u_accel_limit(self) -> np.ndarray:
        """Acceleration limits of ``u`` (9,)."""
        return np.concatenate(
            [
                [self.base.acceleration_limit, self.base.angular_acceleration_limit],
                self.arm.acceleration_limit,
            ]
        )


def default_model_path() -> Path:
    """Path of the packaged ``robot.toml``."""
    return Path(str(resources.files("mmteleop.model").joinpath("robot.toml")))


def load_robot(path: str | Path | None = None) -> RobotModel:
    """Load and validate a robot description.

    Args:
        path: A TOML file; ``None`` loads the packaged Seekur Jr + LWA3.

    Returns:
        The validated model.

    Raises:
        ModelError: A field is missing, not a number, negative where it must be
            positive, of the wrong length, or inconsistent (lower >= upper).
    """
    p = Path(path) if path is not None else default_model_path()
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ModelError("<file>", f"no robot model file at '{p}'", str(p)) from None
    except tomllib.TOMLDecodeError as e:
        raise ModelError("<file>", f"'{p}' is not valid TOML: {e}", str(p)) from None
    return model_from_dict(data)


def model_from_dict(data: dict[str, Any]) -> RobotModel:
    """Build a :class:`RobotModel` from the parsed TOML tables (see :func:`load_robot`)."""
    name = _get(data, "name", "a model name (string)")
    if not isinstance(name, str) or not name:
        raise ModelError("name", "expected a non-empty string", name)

    rows_raw = _get(data, "dh", "an array of [[dh]] tables")
    if not isinstance(rows_raw, list) or not rows_raw:
        raise ModelError("dh", "expected an array of [[dh]] tables", rows_raw)
    rows = []
    for i, r in enumerate(rows_raw):
        key = f"dh[{i}]"
        if not isinstance(r, dict):
            raise ModelError(key, "expected a table with name, type, a, alpha, d, theta", r)
        rname = _get(r, "name", "a row name (string)", key)
        rtype = _get(r, "type", f"one of {JOINT_TYPES}", key)
        if rtype not in JOINT_TYPES:
            raise ModelError(f"{key}.type", f"expected one of {JOINT_TYPES}", rtype)
        rows.append(
            DHRow(
                name=str(rname),
                type=rtype,
                a=_number(r, "a", key),
                alpha=_number(r, "alpha", key),
                d=_number(r, "d", key),
                theta=_number(r, "theta", key),
            )
        )
    if sum(r.type != "fixed" for r in rows) != 10 or [r.type for r in rows if r.type != "fixed"][:3] != [
        "prismatic",
        "prismatic",
        "revolute",
    ]:
        raise ModelError(
            "dh",
            "expected 10 joint rows: base x, y (prismatic), yaw (revolute), then 7 arm joints",
            [r.type for r in rows],
        )

    arm_t = _table(data, "arm")
    joints = _get(arm_t, "joints", "7 arm joint names", "arm")
    if not isinstance(joints, list) or len(joints) != 7:
        raise ModelError("arm.joints", "expected 7 arm joint names", joints)
    vec = {
        k: _vector(arm_t, k, 7, "arm", positive=k not in ("position_lower", "position_upper"))
        for k in (
            "position_lower",
            "position_upper",
            "velocity_limit",
            "acceleration_limit",
            "effort_limit",
            "link_mass",
            "link_radius",
            "armature",
            "damping",
        )
    }
    bad = np.nonzero(vec["position_lower"] >= vec["position_upper"])[0]
    if bad.size:
        i = int(bad[0])
        raise ModelError(
            f"arm.position_lower[{i}]",
            f"must be below arm.position_upper[{i}] = {float(vec['position_upper'][i])!r}",
            float(vec["position_lower"][i]),
        )
    arm = ArmParams(joints=tuple(str(j) for j in joints), **vec)

    base_t = _table(data, "base")
    base = BaseParams(
        velocity_limit=_number(base_t, "velocity_limit", "base", positive=True),
        angular_velocity_limit=_number(base_t, "angular_velocity_limit", "base", positive=True),
        acceleration_limit=_number(base_t, "acceleration_limit", "base", positive=True),
        angular_acceleration_limit=_number(base_t, "angular_acceleration_limit", "base", positive=True),
        mass=_number(base_t, "mass", "base", positive=True),
        size=tuple(_vector(base_t, "size", 3, "base", positive=True)),  # type: ignore[arg-type]
        top_plate_height=_number(base_t, "top_plate_height", "base", positive=True),
        frame_height=_number(base_t, "frame_height", "base", positive=True),
        wheel_radius=_number(base_t, "wheel_radius", "base", positive=True),
        wheelbase=_number(base_t, "wheelbase", "base", positive=True),
        track=_number(base_t, "track", "base", positive=True),
    )

    home_t = _table(data, "home")
    q_home = _vector(home_t, "q", 10, "home")
    lo = np.concatenate([np.full(3, -np.inf), arm.position_lower])
    hi = np.concatenate([np.full(3, np.inf), arm.position_upper])
    out = np.nonzero((q_home < lo) | (q_home > hi))[0]
    if out.size:
        i = int(out[0])
        raise ModelError(
            f"home.q[{i}]",
            f"outside the joint limits [{float(lo[i])!r}, {float(hi[i])!r}]",
            float(q_home[i]),
        )

    om = _table(data, "omni")
    omni = OmniParams(
        L1=_number(om, "L1", "omni", positive=True),
        L2=_number(om, "L2", "omni", positive=True),
        A=_number(om, "A", "omni", positive=True),
        L3=_number(om, "L3", "omni", positive=True),
        J2_0=_number(om, "J2_0", "omni"),
        J3_0=_number(om, "J3_0", "omni"),
        workspace=tuple(_vector(om, "workspace", 3, "omni", positive=True)),  # type: ignore[arg-type]
        max_force=_number(om, "max_force", "omni", positive=True),
        continuous_force=_number(om, "continuous_force", "omni", positive=True),
        max_stiffness=_number(om, "max_stiffness", "omni", positive=True),
        servo_rate=_number(om, "servo_rate", "omni", positive=True),
    )
    ee_t = _table(data, "ee")
    parent = _get(ee_t, "parent", "the name of a DH frame (string)", "ee")
    valid = {"flange"} | {r.name for r in rows}
    if parent not in valid:
        raise ModelError("ee.parent", f"expected one of {sorted(valid)}", parent)
    ee = EEParams(parent=str(parent), rpy=tuple(_vector(ee_t, "rpy", 3, "ee")))  # type: ignore[arg-type]
    return RobotModel(name=name, dh=tuple(rows), arm=arm, base=base, q_home=q_home, omni=omni, ee=ee)


# ---------------------------------------------------------------------------- helpers


def _path(parent: str | None, key: str) -> str:
    return f"{parent}.{key}" if parent else key


def _get(table: dict[str, Any], key: str, expected: str, parent: str | None = None) -> Any:
    if key not in table:
        raise ModelError(_path(parent, key), MSG_MISSING.format(expected=expected))
    return table[key]


def _table(data: dict[str, Any], key: str) -> dict[str, Any]:
    t = _get(data, key, f"a [{key}] table")
    if not isinstance(t, dict):
        raise ModelError(key, f"expected a [{key}] table", t)
    return t


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _number(table: dict[str, Any], key: str, parent: str | None = None, positive: bool = False) -> float:
    field = _path(parent, key)
    v = _get(table, key, "a finite number", parent)
    if not _is_number(v):
        raise ModelError(field, MSG_NOT_NUMBER.format(expected="a finite number", value=v), v)
    if positive and v <= 0:
        raise ModelError(field, MSG_NEGATIVE.format(value=v), v)
    return float(v)


def _vector(
    table: dict[str, Any], key: str, n: int, parent: str | None = None, positive: bool = False
) -> np.ndarray:
    field = _path(parent, key)
    v = _get(table, key, f"a list of {n} finite numbers", parent)
    if not isinstance(v, list):
        raise ModelError(field, MSG_NOT_NUMBER.format(expected=f"a list of {n} finite numbers", value=v), v)
    if len(v) != n:
        raise ModelError(field, MSG_LENGTH.format(n=n, m=len(v)), v)
    for i, x in enumerate(v):
        if not _is_number(x):
            raise ModelError(f"{field}[{i}]", MSG_NOT_NUMBER.format(expected="a finite number", value=x), x)
        if positive and x <= 0:
            raise ModelError(f"{field}[{i}]", MSG_NEGATIVE.format(value=x), x)
    return np.asarray(v, dtype=float)
