"""Property-based fuzz of the wheel model's whole input envelope (issue 14).

Each hypothesis example is a seed for a batch of random states: random soils
(presets and random fields, n 0.5-1.5), wheels r 0.05-0.5 m, slip [-1, 1],
|beta| up to 69 deg, loads 0.5 N to 10 kN (many beyond what the wheel
carries). The properties, in float64 and float32:

* a `successful` state meets its contract, |F_z - W| <= residual_tolerance W;
* no NaN at success, and finite gradients (load and every soil field) there;
* a state reported as beyond capacity really is: F_z at h -> r is below W.

A few batches run in the default suite; thousands of states with `-m slow`.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import terrajax as tj
from contact_cases import random_soils, stack

BATCH = 96
FIELDS = tuple(tj.soils.get("ishigami2006-regolith").as_dict())


def _batch(seed, dtype):
    rng = np.random.default_rng(seed)
    soil = stack(random_soils(rng, BATCH))
    wheel = tj.Wheel(rng.uniform(0.05, 0.5, BATCH), rng.uniform(0.05, 0.3, BATCH))
    state = (
        np.exp(rng.uniform(np.log(0.5), np.log(1e4), BATCH)),
        rng.uniform(-1, 1, BATCH),
        rng.uniform(-1.2, 1.2, BATCH),
    )
    cast = lambda t: jax.tree_util.tree_map(lambda x: np.asarray(x, dtype), t)  # noqa: E731
    return cast(soil), cast(wheel), cast(state)


@jax.jit
def _forces_and_gradients(soil, wheel, load, slip, beta):
    def pull(soil, load):
        f = tj.kernels.wheel_forces(soil, wheel, load, slip, beta)
        return jnp.sum(jnp.where(f.status == 0, f.drawbar_pull + f.side_force, 0.0)), f

    (_, f), grads = jax.value_and_grad(pull, argnums=(0, 1), has_aux=True)(soil, load)
    deep = tj.kernels.forces_at_sinkage(soil, wheel, wheel.radius * (1 - 1e-6), slip, beta)
    return f, grads, deep.normal_force


def _check(seed, dtype):
    soil, wheel, (load, slip, beta) = _batch(seed, dtype)
    f, (g_soil, g_load), capacity = _forces_and_gradients(soil, wheel, load, slip, beta)
    status = np.asarray(f.status)
    ok = status == tj.RESULTS.successful
    fz = np.asarray(f.normal_force, float)
    rtol = tj.residual_tolerance(dtype)
    off = ok & ~(np.abs(fz - load) <= rtol * load)
    assert not off.any(), (seed, np.flatnonzero(off), fz[off], load[off])
    for k in ("drawbar_pull", "side_force", "torque", "sinkage"):
        assert np.all(np.isfinite(np.asarray(getattr(f, k))[ok])), (seed, k)
    grads = [np.asarray(g_load)] + [np.asarray(getattr(g_soil, k)) for k in FIELDS]
    for g in grads:
        assert np.all(np.isfinite(g[ok])), seed
    beyond = status == tj.RESULTS.load_exceeds_capacity
    assert np.all(np.asarray(capacity, float)[beyond] < load[beyond] * (1 + 10 * rtol)), seed
    # Nearly every state is decided: solved, or truly beyond capacity.
    assert np.mean(ok | beyond) >= 0.98, (seed, np.unique(status, return_counts=True))


_FAST = settings(
    max_examples=3, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
_SLOW = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@_FAST
@given(seed=st.integers(0, 2**32 - 1))
def test_fuzz_status_is_true(dtype, seed):
    _check(seed, dtype)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@_SLOW
@given(seed=st.integers(0, 2**32 - 1))
def test_fuzz_status_is_true_thousands(dtype, seed):
    _check(seed, dtype)


def test_float32_state_that_reported_success_with_the_wrong_sinkage():
    # Issue 14: this state gave status 0 and F_z = 0.14 N against a 1.30 N load.
    soil = tj.Soil(
        c=4315.55,
        phi=1.39761,
        kc=2.47579,
        kphi=247038.0,
        n=1.09121,
        kx0=0.00945271,
        kx1=0.0125167,
        ky0=0.0677181,
        ky1=0.0459287,
        rho=1180.61,
        a0=0.279483,
        a1=-0.168834,
        lam=0.0,
    )
    f32 = lambda t: jax.tree_util.tree_map(lambda x: np.float32(x), t)  # noqa: E731
    out = tj.wheel_forces(
        f32(soil),
        f32(tj.Wheel(0.231057, 0.0644132)),
        np.float32(1.30397),
        np.float32(-0.678033),
        np.float32(0.780354),
        throw=False,
    )
    f64 = tj.wheel_forces(soil, tj.Wheel(0.231057, 0.0644132), 1.30397, -0.678033, 0.780354)
    if int(out.status) == tj.RESULTS.successful:
        assert abs(float(out.normal_force) - 1.30397) <= 2e-5 * 1.30397
        assert float(out.sinkage) == pytest.approx(float(f64.sinkage), rel=1e-3)
