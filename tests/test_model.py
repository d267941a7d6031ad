"""The robot description: loading, validation messages, and the generated MJCF/URDF."""

from __future__ import annotations

import re
import tomllib

import mujoco
import numpy as np
import pytest
from conftest import random_configurations
from helpers import assert_close

from mmteleop.errors import MMTeleopError, ModelError
from mmteleop.model import default_model_path, load_robot
from mmteleop.model.mjcf import mjcf_string
from mmteleop.model.urdf import urdf_string

TEXT = default_model_path().read_text()


def _write(tmp_path, text: str):
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


def test_packaged_model_has_the_reference_numbers():
    m = load_robot()
    d = {r.name: r for r in m.dh}
    assert (d["base_yaw"].a, d["arm_1"].d, d["arm_3"].d, d["arm_5"].d, d["arm_7"].d) == (
        -0.35,
        -0.656,
        -0.408,
        -0.3165,
        -0.1927,
    )
    assert m.nq == 10
    assert np.allclose(m.arm.position_upper, [3.1415, 1.97, 3.1415, 1.97, 3.1415, 1.97, 3.1415])
    assert np.allclose(m.u_limit, [1.2, 1.396] + [2.0] * 7)
    assert m.omni.L4 == pytest.approx(0.17)


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (
            lambda t: t.replace("link_mass = [5.99", "link_mass = [-5.99"),
            "arm.link_mass[0]",
            "must be positive, got -5.99",
        ),
        (
            lambda t: re.sub(r"\nmass = 70.0", '\nmass = "heavy"', t),
            "base.mass",
            "expected a finite number, got 'heavy'",
        ),
        (
            lambda t: re.sub(r"\nvelocity_limit = 1.2 .*", "", t),
            "base.velocity_limit",
            "is missing; expected a finite number",
        ),
        (
            lambda t: t.replace("effort_limit = [370.0, 370.0, ", "effort_limit = [370.0, "),
            "arm.effort_limit",
            "expected 7 entries, got 6",
        ),
        (
            lambda t: t.replace('type = "revolute"\na = -0.35', 'type = "spherical"\na = -0.35'),
            "dh[3].type",
            "expected one of ('fixed', 'prismatic', 'revolute')",
        ),
        (lambda t: t.replace("d = -0.408", 'd = "long"'), "dh[6].d", "expected a finite number, got 'long'"),
        (lambda t: t.replace("L1 = 0.135", "L1 = 0"), "omni.L1", "must be positive, got 0"),
        (
            lambda t: t.replace("q = [0.0, 0.0, 0.0, 0.0, -0.8", "q = [0.0, 0.0, 0.0, 0.0, -2.5"),
            "home.q[4]",
            "outside the joint limits [-1.97, 1.97]",
        ),
        (
            lambda t: t.replace("position_lower = [-3.1415, -1.97", "position_lower = [-3.1415, 2.5"),
            "arm.position_lower[1]",
            "must be below arm.position_upper[1] = 1.97",
        ),
    ],
)
def test_bad_model_fields_are_named(tmp_path, edit, field, message):
    text = edit(TEXT)
    assert text != TEXT
    with pytest.raises(ModelError) as e:
        load_robot(_write(tmp_path, text))
    assert e.value.field == field
    assert str(e.value) == f"robot model field '{field}': {message}"
    assert isinstance(e.value, MMTeleopError)


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ModelError, match="no robot model file at"):
        load_robot(tmp_path / "nope.toml")
    with pytest.raises(ModelError, match="is not valid TOML"):
        load_robot(_write(tmp_path, "name = "))


def test_mjcf_is_generated_from_the_toml(tmp_path):
    # Change a link length in the TOML: the generated MJCF follows, and FK still agrees.
    from mmteleop.kinematics import MobileManipulator

    text = TEXT.replace("d = -0.408", "d = -0.5")
    model = load_robot(_write(tmp_path, text))
    mj = mujoco.MjModel.from_xml_string(mjcf_string(model))
    data = mujoco.MjData(mj)
    mm = MobileManipulator(model)
    for q in random_configurations(mm, 20, seed=11):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        assert_close(data.site_xpos[mj.site("flange").id], mm.fk(q)[:3, 3], 1e-9, "flange")


def test_mjcf_carries_limits_masses_and_actuators():
    m = load_robot()
    mj = mujoco.MjModel.from_xml_string(mjcf_string(m))
    for i, name in enumerate(m.arm.joints):
        j = mj.joint(name)
        assert_close(j.range, [m.arm.position_lower[i], m.arm.position_upper[i]], 1e-12, name)
        assert mj.body(name).mass[0] == pytest.approx(m.arm.link_mass[i])
        assert_close(
            mj.actuator(name).ctrlrange, [-m.arm.effort_limit[i], m.arm.effort_limit[i]], 1e-12, name
        )
    assert mj.body("base_yaw").mass[0] == pytest.approx(m.base.mass)
    assert mj.nu == 10
    assert mj.site("arm_6").id >= 0 and mj.site("flange").id >= 0
    # the floor is base.frame_height below the base frame
    assert mj.geom("floor").pos[2] == pytest.approx(-m.base.frame_height)


def test_urdf_kinematics_match(mm):
    text = urdf_string()
    # MuJoCo reads URDF; keep the fixed frames as bodies to look at them.
    text = text.replace(
        '<robot name="seekur_jr_lwa3">',
        '<robot name="seekur_jr_lwa3"><mujoco><compiler fusestatic="false"/></mujoco>',
        1,
    )
    mj = mujoco.MjModel.from_xml_string(text)
    data = mujoco.MjData(mj)
    assert [mj.joint(i).name for i in range(mj.njnt)] == list(mm.model.joint_names)
    for q in random_configurations(mm, 50, seed=12):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        for body, frame in (("flange", "flange"), ("arm_6_frame", "arm_6")):
            T = mm.fk(q, frame)
            b = mj.body(body).id
            assert_close(data.xpos[b], T[:3, 3], 1e-9, body)
            assert_close(data.xmat[b].reshape(3, 3), T[:3, :3], 1e-9, body)


def test_toml_is_the_only_source_of_numbers():
    # Every DH number in the MJCF traces to robot.toml: parse both and compare lengths.
    data = tomllib.loads(TEXT)
    lengths = {abs(r["d"]) for r in data["dh"]} | {abs(r["a"]) for r in data["dh"]}
    xml = mjcf_string()
    for value in lengths - {0.0}:
        assert f"{value:.17g}".rstrip("0") in xml


def test_errors_survive_pickling_between_processes():
    import pickle

    from mmteleop.errors import ConfigError, InvalidInputError

    for e in (ModelError("a.b", "bad", 3), InvalidInputError("q", "x", "y"), ConfigError("k", "m")):
        back = pickle.loads(pickle.dumps(e))
        assert type(back) is type(e) and str(back) == str(e)
