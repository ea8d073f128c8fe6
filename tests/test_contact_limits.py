"""The contact model's analytic limits and the trends of paper Fig. 5.

Limits derived independently: F_y odd in the slip angle and zero at beta = 0,
the normal-stress integrals in closed form without shear, bulldozing only
with a slip angle; and the paper's Fig. 5 trends of drawbar pull and side
force over slip and slip angle, with sweeps equal to pointwise calls.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj
from contact_cases import PAPER_WHEEL, REGOLITH


# ---------------------------------------------------------------- analytic limits


def test_side_force_zero_at_zero_slip_angle_and_odd():
    slips = jnp.linspace(-1.0, 1.0, 9)
    f0 = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, slips, 0.0)
    assert np.all(np.asarray(f0.side_force) == 0.0)
    beta = jnp.radians(jnp.array([3.0, 17.0, 45.0]))[:, None]
    plus = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, slips, beta)
    minus = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, slips, -beta)
    np.testing.assert_array_equal(plus.side_force, -minus.side_force)
    assert np.all(np.asarray(plus.side_force) > 0)
    # Everything else is even in beta.
    for k in ("drawbar_pull", "torque", "sinkage"):
        np.testing.assert_array_equal(getattr(plus, k), getattr(minus, k))


def _closed_form_normal_only(soil, wheel, h, slip):
    """F_x, F_z for c = 0, phi -> 0, n = 1 (no shear): integrals in closed form.

    Front: int (cos t - cf) {sin t, cos t} dt; rear: the same at the
    equivalent angle te = tf - k (t - tr), k = (tf - tm)/(tm - tr), using
    product-to-sum identities on linear arguments.
    """
    r, b = wheel.radius, wheel.width
    tf = math.acos(1 - h / r)
    tr = -math.acos(1 - soil.lam * h / r)
    tm = (soil.a0 + soil.a1 * slip) * tf
    cf = math.cos(tf)
    modulus = soil.kc / b + soil.kphi
    # Front region.
    fx_front = -((math.cos(tm) - cf) ** 2) / 2
    fz_front = (
        0.5 * (tf - tm)
        + 0.25 * (math.sin(2 * tf) - math.sin(2 * tm))
        - cf * (math.sin(tf) - math.sin(tm))
    )
    # Rear region: cos(te) sin t = [sin(t + te) + sin(t - te)]/2, te = A - k t.
    k = (tf - tm) / (tm - tr)
    a = tf + k * tr

    def int_sin(p, q):  # int_tr^tm sin(p t + q) dt
        return -(math.cos(p * tm + q) - math.cos(p * tr + q)) / p

    def int_cos(p, q):
        return (math.sin(p * tm + q) - math.sin(p * tr + q)) / p

    i_cos_te_sin = 0.5 * (int_sin(1 - k, a) + int_sin(1 + k, -a))
    i_cos_te_cos = 0.5 * (int_cos(1 - k, a) + int_cos(1 + k, -a))
    i_sin = math.cos(tr) - math.cos(tm)
    i_cos = math.sin(tm) - math.sin(tr)
    fx_rear = -(i_cos_te_sin - cf * i_sin)
    fz_rear = i_cos_te_cos - cf * i_cos
    scale = r * b * modulus * r
    return scale * (fx_front + fx_rear), scale * (fz_front + fz_rear)


#: The integrands are analytic here (n = 1). Measured worst: 1.8e-9 (of F_x,
#: a difference of larger terms) at 8 nodes, where the quadrature's share is
#: 6.9e-11 (the graded end panels raise their polynomial degree) and the rest
#: the default level's shorter sin/cos/log polynomials; 9.8e-12 at 24 (F_x
#: keeps a shear of order tan(1e-12) that the closed form leaves out).
CLOSED_FORM_RTOL = {tj.DEFAULT_NODES: 5e-9, tj.REFERENCE_NODES: 3e-11}


@pytest.mark.parametrize("nodes", [tj.DEFAULT_NODES, tj.REFERENCE_NODES])
def test_shear_vanishes_without_cohesion_and_friction(nodes):
    soil = REGOLITH.replace(c=0.0, phi=1e-12, n=1.0)
    for slip, h in [(0.3, 0.012), (-0.6, 0.02), (1.0, 0.03)]:
        f = tj.forces_at_sinkage(soil, PAPER_WHEEL, h, slip, 0.2, nodes=nodes)
        fx, fz = _closed_form_normal_only(soil, PAPER_WHEEL, h, slip)
        assert abs(float(f.torque)) < 1e-9 * float(f.normal_force) * 0.09
        assert float(f.drawbar_pull) == pytest.approx(fx, rel=CLOSED_FORM_RTOL[nodes])
        assert float(f.normal_force) == pytest.approx(fz, rel=CLOSED_FORM_RTOL[nodes])


def test_bulldozing_zero_at_zero_slip_angle_only():
    no_shear = REGOLITH.replace(ky0=1e3, ky1=0.0)  # tau_y ~ 0: side force is bulldozing
    tiny = tj.forces_at_sinkage(no_shear, PAPER_WHEEL, 0.015, 0.2, 1e-9).side_force
    zero = tj.forces_at_sinkage(no_shear, PAPER_WHEEL, 0.015, 0.2, 0.0).side_force
    assert float(zero) == 0.0
    assert float(tiny) > 0.0


# ---------------------------------------------------------------- Fig. 5 trends


@pytest.fixture(scope="module")
def fig5_grid():
    # 17 x 7 = 119 points in blocks of 10: the last block is shifted back to
    # end at the last point (it recomputes one point of the block before).
    return tj.sweep(
        REGOLITH,
        PAPER_WHEEL,
        load=np.array([64.7]),
        slip=np.linspace(0.0, 0.8, 17),
        slip_angle=np.radians(np.arange(0.0, 31.0, 5.0)),
        chunk=10,
    )


def test_fig5_trends(fig5_grid):
    """Paper Fig. 5 / §3.3, for s in [0, 0.8] and beta in [0, 30] deg (Table 1 soil).

    In this model each trend holds over that whole range, except that the
    side force is zero (not rising) at beta = 0.
    """
    g = fig5_grid
    assert np.all(np.asarray(g.status) == 0)
    dp, fy, tq = (np.asarray(a)[0] for a in (g.drawbar_pull, g.side_force, g.torque))
    assert np.all(np.diff(dp, axis=0) > 0)  # rises with slip
    assert np.all(np.diff(dp, axis=1) < 0)  # falls with slip angle
    assert np.all(np.diff(fy[:, 1:], axis=0) < 0)  # side force falls with slip (beta > 0)
    assert np.all(np.diff(fy, axis=1) > 0)  # and rises with slip angle
    assert np.all(np.diff(tq, axis=0) > 0)  # torque rises with slip
    assert np.all(np.diff(tq, axis=1) < 0)  # and falls with slip angle


def test_sweep_matches_pointwise_calls(fig5_grid):
    g = fig5_grid
    s, b = np.meshgrid(g.coords["slip"], g.coords["slip_angle"], indexing="ij")
    direct = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, s, b)
    for k in ("drawbar_pull", "side_force", "torque", "sinkage"):
        np.testing.assert_allclose(
            np.asarray(getattr(g, k))[0], getattr(direct, k), rtol=1e-12, atol=1e-12
        )


def test_sweep_with_slope_axis_uses_normal_load():
    slope = np.radians([0.0, 20.0])
    g = tj.sweep(
        REGOLITH,
        PAPER_WHEEL,
        load=np.array([60.0]),
        slip=np.array([0.3]),
        slip_angle=np.array([0.1]),
        slope=slope,
        chunk=1,
    )
    assert g.dims == ("load", "slip", "slip_angle", "slope")
    direct = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 60.0 * np.cos(slope), 0.3, 0.1)
    np.testing.assert_allclose(np.asarray(g.drawbar_pull)[0, 0, 0], direct.drawbar_pull, rtol=1e-12)
    np.testing.assert_allclose(g.normal_load()[0, 0, 0], 60.0 * np.cos(slope))
