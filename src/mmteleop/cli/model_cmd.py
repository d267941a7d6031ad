"""``mmteleop model show|export``: inspect the robot model and generate MJCF/URDF."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from mmteleop.kinematics import MobileManipulator
from mmteleop.model import load_robot
from mmteleop.model.mjcf import mjcf_string
from mmteleop.model.urdf import urdf_string


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``model`` command group."""
    p = sub.add_parser("model", help="inspect the robot model or export it as MJCF/URDF")
    msub = p.add_subparsers(dest="model_command", metavar="ACTION", required=True)

    show = msub.add_parser("show", help="print frames, limits, and pose and manipulability at home")
    show.add_argument("--model", type=Path, default=None, help="robot TOML (default: packaged)")
    show.set_defaults(func=cmd_show)

    exp = msub.add_parser("export", help="generate the MuJoCo MJCF or the URDF from robot.toml")
    exp.add_argument("--format", choices=("mjcf", "urdf"), required=True, help="output format")
    exp.add_argument("--model", type=Path, default=None, help="robot TOML (default: packaged)")
    exp.add_argument("--out", type=Path, default=None, help="output file (default: stdout)")
    exp.set_defaults(func=cmd_export)


def model_summary(mm: MobileManipulator) -> str:
    """The text of ``mmteleop model show``."""
    m = mm.model
    q = mm.q_home
    F = mm.frames(q)
    lines = [f"model {m.name}: {mm.nq} coordinates q = [x, y, phi, qa1..qa7], u = [v, omega, qa_dot]"]
    lines.append("")
    lines.append("DH frames at home (world position [m]):")
    for name, T in zip(mm.frame_names, F, strict=True):
        x, y, z = T[:3, 3]
        lines.append(f"  {name:<10s} {x:+8.4f} {y:+8.4f} {z:+8.4f}")
    lines.append("")
    lines.append("arm limits:   lower [rad]  upper [rad]  vel [rad/s]  acc [rad/s^2]  effort [N m]")
    a = m.arm
    for i, j in enumerate(a.joints):
        lines.append(
            f"  {j:<10s} {a.position_lower[i]:+10.4f}  {a.position_upper[i]:+10.4f}"
            f"  {a.velocity_limit[i]:10.3f}  {a.acceleration_limit[i]:12.3f}  {a.effort_limit[i]:11.1f}"
        )
    b = m.base
    lines.append(
        f"base: |v| <= {b.velocity_limit} m/s, |omega| <= {b.angular_velocity_limit} rad/s, mass {b.mass} kg"
    )
    lines.append("")
    T = F[-1]
    lines.append("home q = " + np.array2string(q, precision=4, separator=", "))
    lines.append(
        "flange at home: p = "
        + np.array2string(T[:3, 3], precision=4, separator=", ")
        + " m, R =\n"
        + np.array2string(T[:3, :3], precision=4, separator=", ")
    )
    lines.append("manipulability at home:")
    for measure, moving in (("w", False), ("w2", False), ("w5", True), ("P_ba", True), ("P_a", False)):
        v = mm.manipulability(q, measure, base_moving=moving)
        jac = "Jbar (base moving)" if moving else "J_a (arm)"
        lines.append(f"  {measure:<5s} = {v:.5f}  of {jac}")
    return "\n".join(lines)


def cmd_show(args: argparse.Namespace) -> int:
    """Print the model summary."""
    print(model_summary(MobileManipulator(load_robot(args.model))))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """Write the MJCF or URDF generated from the robot TOML."""
    model = load_robot(args.model)
    text = mjcf_string(model) if args.format == "mjcf" else urdf_string(model)
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        print(f"wrote {args.format.upper()} to {args.out}")
    return 0
