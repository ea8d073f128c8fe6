"""Start designs of a multi-start fit (`fitting._design`) and the choice of the
winning start. Private on purpose where the layout in transformed space is the
subject: it is fitting's internal parameterisation."""

import jax.numpy as jnp
import numpy as np
import pytest

import fitting
import terrajax as tj
from fitting import _core, _design, _start, _transforms


def test_halton_points_are_radical_inverses():
    """Points 1..n of the Halton sequence: the digits of i in base p mirrored about
    the radix point (independent: written out by hand for bases 2, 3, 5)."""
    pts = _design.halton(6, 3)
    np.testing.assert_array_equal(pts[:, 0], [1 / 2, 1 / 4, 3 / 4, 1 / 8, 5 / 8, 3 / 8])
    np.testing.assert_allclose(pts[:, 1], [1 / 3, 2 / 3, 1 / 9, 4 / 9, 7 / 9, 2 / 9], rtol=1e-15)
    np.testing.assert_allclose(pts[:, 2], [1 / 5, 2 / 5, 3 / 5, 4 / 5, 1 / 25, 6 / 25], rtol=1e-15)
    many = _design.halton(128, 9)
    assert (many > 0).all() and (many < 1).all()
    # space-filling: every coordinate's 128 points cover each eighth of [0, 1)
    for j in range(9):
        assert np.unique(np.floor(many[:, j] * 8)).size == 8, j
    with pytest.raises(ValueError, match="at most 20 dimensions, got 21"):
        _design.halton(4, 21)


def test_start_designs_begin_at_the_initial_soil():
    u0 = np.array([0.3, -1.0, 2.0])
    sign = _design.start_design(u0, 6, "sign")
    halton = _design.start_design(u0, 128, "halton")
    for starts in (sign, halton):
        np.testing.assert_array_equal(starts[0], u0)
    np.testing.assert_allclose(np.abs(sign[1:] - u0), 0.5, rtol=1e-15)
    width = _design.HALTON_HALF_WIDTH
    assert np.abs(halton - u0).max() < width and np.abs(halton - u0).max() > 0.95 * width
    assert np.unique(halton, axis=0).shape[0] == 128
    # lead coordinates take the lowest bases: coordinate 2 gets base 2's points
    led = _design.start_design(u0, 8, "halton", lead=[2])
    np.testing.assert_allclose(led[1:, 2] - u0[2], width * (2 * _design.halton(7, 1)[:, 0] - 1))
    np.testing.assert_allclose(led[1:, 0] - u0[0], width * (2 * _design.halton(7, 2)[:, 1] - 1))
    with pytest.raises(ValueError, match="design must be one of"):
        _design.start_design(u0, 4, "grid")
    with pytest.raises(ValueError, match="design must be one of"):
        fitting.FitOptions(design="grid")


def test_a_skid_field_freed_from_zero_starts_switched_on():
    """A free skid field that the initial soil has off (0) is centred at its typical
    value: at its floor the box map's slope is ~0.02 of its peak and the unit map's
    1e-9, so no start could leave it. Fields given a value keep it."""
    soil = tj.soils.get("ishigami2006-regolith")
    free = ("c", "n1_skid", "front_bulldozing", "skid_transition")
    base, spec, scales, u, *_ = _start.setup(soil, free, {}, [0.05], 1)
    start = _transforms.unpack(spec, jnp.asarray(u[0]), jnp.asarray(scales), base)
    assert float(start.n1_skid) == pytest.approx(0.5, rel=1e-12)
    assert float(start.front_bulldozing) == pytest.approx(1.0, rel=1e-12)
    assert float(start.skid_transition) == pytest.approx(0.5, rel=1e-12)
    assert float(start.c) == pytest.approx(float(soil.c), rel=1e-12)
    given = soil.replace(n1_skid=0.2, front_bulldozing=3.0)
    base, spec, scales, u, *_ = _start.setup(given, free[:3], {}, [0.05], 1)
    start = _transforms.unpack(spec, jnp.asarray(u[0]), jnp.asarray(scales), base)
    assert float(start.n1_skid) == pytest.approx(0.2, rel=1e-12)
    assert float(start.front_bulldozing) == pytest.approx(3.0, rel=1e-12)


def test_a_start_whose_rows_fail_does_not_win():
    """Of two polished starts, the one with the lower cost but a failing row (status
    != 0) loses to one whose rows all succeed; with no such start the lowest cost
    wins. A one-parameter objective with two minima, r(u) = (u^2 - 1, 0.3 u + 0.1): the
    minimum near u = -1 costs less than the one near u = +1 (0.5 r.r, independent
    closed form below), and its rows 'fail' where u < 0."""

    def fn_with(fail_below):
        def fn(u):
            r = jnp.stack([u[0] ** 2 - 1.0, 0.3 * u[0] + 0.1])
            jac = jnp.stack([2.0 * u[0], 0.3])[:, None]
            status = jnp.where(u[0] < fail_below, 2, 0) * jnp.ones((2,), jnp.int32)
            return 0.5 * r @ r, jac.T @ r, jac.T @ jac, (r, status)

        return fn

    ctl = _core.Controls(
        screen_iter=jnp.asarray(3),
        max_iter=jnp.asarray(200),
        ftol=jnp.asarray(1e-14),
        xtol=jnp.asarray(1e-13),
        gtol=jnp.asarray(1e-14),
        absolute_sigma=jnp.asarray(False),
        polish=jnp.asarray(2),
    )
    cfg = _core.Config(None, 8, "lm", 0, 1, False)
    starts = jnp.array([[1.4], [-1.4]])
    inf = jnp.full((2,), jnp.inf)

    def carries(sol):
        return jnp.all(sol.aux[1] == 0)

    cost = lambda u: 0.5 * ((u**2 - 1) ** 2 + (0.3 * u + 0.1) ** 2)  # noqa: E731
    grid = np.linspace(-1.3, 1.3, 260001)
    left = grid[grid < 0][np.argmin(cost(grid[grid < 0]))]
    right = grid[grid > 0][np.argmin(cost(grid[grid > 0]))]
    assert cost(left) < cost(right)
    sol, _, final = _core._multistart(fn_with(0.0), starts, starts, inf, 2, ctl, cfg, carries)
    assert float(sol.x[0]) == pytest.approx(right, abs=1e-4)
    assert np.isfinite(np.asarray(final)).all()
    sol, _, _ = _core._multistart(fn_with(-9.0), starts, starts, inf, 2, ctl, cfg, carries)
    assert float(sol.x[0]) == pytest.approx(left, abs=1e-4)


def test_the_default_plan_fills_only_what_the_options_leave_open():
    """`with_plan`: a braking fit's open fields take the plan (128 Halton starts, 12
    screening iterations, the best 16 polished); a user's start count is polished
    whole and a user's design or screen length is kept; the vmapped L-BFGS screen
    keeps at most 16 starts."""
    from fitting import _options

    skid = ("c", "phi", "n1_skid", "front_bulldozing")
    opts = _options.with_plan(fitting.FitOptions(), skid)
    assert (opts.starts, opts.design, opts.screen_iter, opts.polish) == (128, "halton", 12, 16)
    opts = _options.with_plan(fitting.FitOptions(starts=32), skid)
    assert (opts.starts, opts.design, opts.polish) == (32, "halton", None)
    opts = _options.with_plan(fitting.FitOptions(design="sign", screen_iter=6), skid)
    assert (opts.design, opts.screen_iter) == ("sign", 6)
    opts = _options.with_plan(fitting.FitOptions(screen="lbfgs"), skid)
    assert (opts.starts, opts.polish) == (16, None)
    opts = _options.with_plan(fitting.FitOptions(), ("c", "phi"))
    assert (opts.starts, opts.design, opts.screen_iter, opts.polish) == (4, "sign", 6, None)
