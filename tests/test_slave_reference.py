"""method="thesis" against the literal numpy transcription in benchmarks/."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from thesis_reference_slave import ThesisReference  # noqa: E402

from mmteleop.control.slave import SlaveConfig, SlaveController  # noqa: E402
from mmteleop.kinematics import MobileManipulator  # noqa: E402

MM = MobileManipulator.default()


def reference(cfg: SlaveConfig, grad_eps: float = 0.1) -> ThesisReference:
    return ThesisReference(
        hierarchy=cfg.thesis_hierarchy,
        delta_l=cfg.delta_l, delta_h=cfg.delta_h, c_alpha=cfg.c_alpha, kappa1=cfg.kappa1,
        kappa2=cfg.kappa2, epsilon=cfg.epsilon, delta=cfg.delta,
        singular_pa=cfg.thesis_singular_pa, singular_angle=cfg.thesis_singular_angle,
        singular_speed=cfg.thesis_singular_speed, grad_eps=grad_eps,
    )  # fmt: skip


@pytest.mark.parametrize("hierarchy", ["strict", "printed"])
@pytest.mark.parametrize("kappa1", [0.0, 20.0])
def test_thesis_method_matches_the_literal_transcription(kappa1: float, hierarchy: str) -> None:
    """Closed loop through limits, base switches and singular poses: same u.

    With kappa1 > 0 the reference's forward difference (6.6) is biased by O(eps); with a
    tiny eps it converges to the exact gradient method="thesis" uses. Both readings of
    the limit hierarchy (docs/slave.md): the reference builds the projectors explicitly.
    """
    cfg = SlaveConfig(
        ee_frame="flange", method="thesis", kappa1=kappa1, limit_acceleration=False,
        thesis_hierarchy=hierarchy,
    )  # fmt: skip
    ctrl = SlaveController(cfg)
    ref = reference(cfg, grad_eps=1e-7 if kappa1 else 0.1)
    rng = np.random.default_rng(20)
    q = MM.q_home.copy()
    dt = 0.01
    moved = limited = 0
    tw = np.zeros(6)
    for k in range(1000):
        if k % 50 == 0:
            tw = rng.normal(size=6) * np.r_[0.15, 0.15, 0.15, 0.4, 0.4, 0.4]
        cmd = ctrl.step(q, tw, dt)
        u_ref = ref.step(q, tw)
        assert cmd.base_moving == ref.moving
        np.testing.assert_allclose(cmd.u, u_ref, atol=1e-5 if kappa1 else 1e-10)
        moved += cmd.base_moving
        limited += bool(cmd.active_limits)
        q = q + MM.M(q) @ cmd.u * dt
    assert moved > 50 and limited > 10  # the run did exercise both


def test_forward_difference_of_the_thesis_is_biased() -> None:
    """The eps = 0.1 gradient (6.6) differs from the exact one by O(eps)."""
    cfg = SlaveConfig(ee_frame="flange", method="thesis")
    q = MM.q_home.copy()
    q[6] = -1.0
    g_fd = reference(cfg).grad_P(q, False)
    g = MM.manipulability_gradient(q, "P_a")
    err = np.linalg.norm(g_fd - g) / np.linalg.norm(g)
    assert err > 0.01  # 2.6 % here
