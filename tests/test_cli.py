"""The command line: help on every command, model show, model export."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import pytest

from mmteleop.cli import build_parser, main


def _subcommands(parser, prefix=()):
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                yield (*prefix, name)
                yield from _subcommands(sub, (*prefix, name))


def test_every_command_has_help(capsys):
    commands = list(_subcommands(build_parser()))
    assert ("model", "show") in commands and ("model", "export") in commands
    for cmd in commands:
        with pytest.raises(SystemExit) as e:
            main([*cmd, "--help"])
        assert e.value.code == 0
        out = capsys.readouterr().out
        assert out.startswith("usage: mmteleop " + " ".join(cmd))


def test_model_show_prints_frames_limits_and_home(capsys):
    assert main(["model", "show"]) == 0
    out = capsys.readouterr().out
    for token in ("arm_6", "flange at home", "P_a", "effort", "base: |v| <= 1.2 m/s"):
        assert token in out


def test_model_export_writes_loadable_files(tmp_path):
    mj = tmp_path / "robot.xml"
    ur = tmp_path / "robot.urdf"
    assert main(["model", "export", "--format", "mjcf", "--out", str(mj)]) == 0
    assert main(["model", "export", "--format", "urdf", "--out", str(ur)]) == 0
    assert mujoco.MjModel.from_xml_path(str(mj)).nq == 10
    assert mujoco.MjModel.from_xml_path(str(ur)).nq == 10


def test_bad_model_file_is_a_one_line_error(tmp_path):
    bad = tmp_path / "r.toml"
    bad.write_text("name = 'x'\n")
    r = subprocess.run(
        [sys.executable, "-m", "mmteleop.cli", "model", "show", "--model", str(bad)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert (
        r.stderr.strip()
        == "mmteleop: error: robot model field 'dh': is missing; expected an array of [[dh]] tables"
    )


def test_demo_runs_the_experiments_command_with_its_own_defaults(tmp_path):
    from mmteleop.cli import build_parser
    from mmteleop.cli.demo_cmd import demo_arguments

    parser = build_parser()
    ns = demo_arguments(parser, tmp_path / "d")
    reference = parser.parse_args(["experiments"])
    # every option experiments knows, with its default; only the folder differs
    assert set(vars(ns)) == set(vars(reference))
    assert {k: v for k, v in vars(ns).items() if k != "out"} == {
        k: v for k, v in vars(reference).items() if k != "out"
    }
    assert ns.out == tmp_path / "d" and ns.methods is None and ns.plant == "mujoco"
