"""Contact kernel benchmark: wheel forces with the sinkage solve, states/s.

Candidates, timed interleaved in one process on the same random states:

* terrajax `_wheel_forces` (jitted, validation-free kernel) in float64 and
  float32, on the default JAX device;
* `benchmarks.baselines.numpy_wheel_forces`: vectorised NumPy, 4 panels x 22
  nodes, Illinois sinkage solve (host CPU);
* `benchmarks.baselines.scipy_wheel_forces_pointwise`: per-state Python loop
  over scipy quad (epsrel 1e-10) + brentq (host CPU), on a subset.

Accuracy: the SciPy results on the subset are the reference; each candidate
reports max over F_x, F_y, F_z, T/r of |value - reference| / load there.

Run alone: ``PYTHONPATH=. python3 -m benchmarks run --only contact``.
"""

from __future__ import annotations

import numpy as np

from ._common import block, interleaved, print_table, timed

RADIUS, WIDTH = 0.09, 0.11  # m, the Ishigami (2006) test wheel
SOIL = "ishigami2006-regolith"


def states(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random in-domain states: load 10-80 N, slip [-0.9, 0.9], |beta| <= 30 deg."""
    rng = np.random.default_rng(seed)
    return dict(load=rng.uniform(10.0, 80.0, n), slip=rng.uniform(-0.9, 0.9, n),
                slip_angle=rng.uniform(-np.deg2rad(30.0), np.deg2rad(30.0), n))


def _error(out: dict, ref: dict, load: np.ndarray) -> float:
    """max |value - reference| / load over F_x, F_y, F_z, T/r (NaN-safe)."""
    errs = []
    for key, scale in (("drawbar_pull", 1.0), ("side_force", 1.0), ("normal_force", 1.0),
                       ("torque", 1.0 / RADIUS)):
        d = np.abs(np.asarray(out[key], float) - ref[key]) * scale / load
        errs.append(np.max(np.where(np.isfinite(d), d, np.inf)))
    return float(max(errs))


def run(quick: bool = False, budget_s: float = 120.0, n_states: int | None = None,
        n_scipy: int | None = None, n_numpy: int | None = None) -> dict:
    """Measure states/s of the JAX kernel (f64, f32) and both baselines.

    Args:
        quick: small sizes, few repeats (smoke run).
        budget_s: rough wall-time budget for the timed rounds, s.
        n_states: states per batch (default 8192, quick 256).
        n_scipy: states for the per-point SciPy baseline (default 16, quick 2).
        n_numpy: states for the NumPy baseline (default min(n_states, 8192):
            its rate is flat in the batch size past a few thousand states,
            and 2**20 states, the GPU batch, would take minutes on the host).

    Returns:
        JSON-ready dict: per candidate the timing summary (s per batch),
        states/s, compile time, accuracy vs SciPy; ratios.
    """
    import jax
    import jax.numpy as jnp

    import terrajax as tj
    from terrajax.kernels import wheel_forces as _wheel_forces

    from .baselines import numpy_wheel_forces, scipy_wheel_forces_pointwise

    n = n_states or (256 if quick else 8192)
    n_sp = n_scipy or (2 if quick else 16)
    repeats = 3 if quick else 9
    soil, wheel = tj.soils.get(SOIL), tj.Wheel(RADIUS, WIDTH)
    soil_dict = {k: float(v) for k, v in soil.as_dict().items()}
    n_np = n_numpy or min(n, 8192)
    st = states(n)
    st_np = {k: v[:n_np] for k, v in st.items()}
    kernel = jax.jit(_wheel_forces, static_argnames="nodes")
    device = jax.devices()[0]

    with jax.enable_x64(True):
        compiled, args = {}, {}
        for dt in ("float64", "float32"):
            a = tuple(jax.device_put(jnp.asarray(st[k], dt), device)
                      for k in ("load", "slip", "slip_angle"))
            args[dt] = a
            t, c = timed(lambda: kernel.lower(soil, wheel, *a, 9.80665,
                                              nodes=tj.DEFAULT_NODES).compile())
            compiled[dt] = (c, t)
        sub = {k: v[:n_sp] for k, v in st.items()}

        def jax_call(dt, a):
            return lambda: block(compiled[dt][0](soil, wheel, *a, 9.80665))

        cands = {
            "terrajax_f64": jax_call("float64", args["float64"]),
            "terrajax_f32": jax_call("float32", args["float32"]),
            "numpy_f64": lambda: numpy_wheel_forces(soil_dict, RADIUS, WIDTH, st_np["load"],
                                                    st_np["slip"], st_np["slip_angle"]),
            "scipy_pointwise_f64": lambda: scipy_wheel_forces_pointwise(
                soil_dict, RADIUS, WIDTH, sub["load"], sub["slip"], sub["slip_angle"]),
        }
        for fn in cands.values():  # warm-up (caches, first-touch)
            fn()
        timing = interleaved(cands, repeats, budget_s=budget_s)

        # Accuracy on the SciPy subset.
        ref = scipy_wheel_forces_pointwise(soil_dict, RADIUS, WIDTH, sub["load"], sub["slip"],
                                           sub["slip_angle"])
        outs = {dt: compiled[dt][0](soil, wheel, *args[dt], 9.80665) for dt in compiled}
        steps = {dt: int(np.max(np.asarray(o.num_steps))) for dt, o in outs.items()}
        ok = {dt: int(np.sum(np.asarray(o.status) == 0)) for dt, o in outs.items()}
        outs = {f"terrajax_f{dt[5:]}": {k: np.asarray(getattr(o, k), float)[:n_sp]
                                        for k in ref} for dt, o in outs.items()}
        np_out = numpy_wheel_forces(soil_dict, RADIUS, WIDTH, sub["load"], sub["slip"],
                                    sub["slip_angle"])
        outs["numpy_f64"] = {k: np.asarray(np_out[k])[:n_sp] for k in ref}

    sizes = {"terrajax_f64": n, "terrajax_f32": n, "numpy_f64": n_np, "scipy_pointwise_f64": n_sp}
    res = {"n_states": n, "n_numpy": n_np, "n_scipy": n_sp, "soil": SOIL, "wheel": [RADIUS, WIDTH],
           "nodes_per_panel": tj.DEFAULT_NODES, "panels": 4,
           "kernel_device": str(device.device_kind), "baseline_device": "host CPU",
           "newton_steps_batch": steps, "successful_states": ok, "candidates": {}}
    for name, s in timing.items():
        entry = dict(timing=s, states=sizes[name], states_per_s=sizes[name] / s["median"],
                     states_per_s_iqr=[sizes[name] / s["p75"], sizes[name] / s["p25"]],
                     # The SciPy baseline is the reference itself (epsrel 1e-10).
                     max_err_vs_scipy=(_error(outs[name], ref, sub["load"])
                                       if name in outs else None))
        if name.startswith("terrajax"):
            entry["compile_s"] = compiled["float" + name[-2:]][1]
            entry["dtype"] = "float" + name[-2:]
        res["candidates"][name] = entry
    c = res["candidates"]
    for name in ("terrajax_f64", "terrajax_f32"):
        c[name]["x_numpy"] = c[name]["states_per_s"] / c["numpy_f64"]["states_per_s"]
        c[name]["x_scipy"] = c[name]["states_per_s"] / c["scipy_pointwise_f64"]["states_per_s"]

    rows = []
    for name, e in c.items():
        s = e["timing"]
        rows.append([name, e["states"], f"{e['states_per_s']:.4g}",
                     f"{s['rel_iqr'] * 100:.0f}%", s["n"],
                     f"{e.get('x_numpy', float('nan')):.3g}",
                     f"{e.get('x_scipy', float('nan')):.3g}",
                     ("reference" if e["max_err_vs_scipy"] is None
                      else f"{e['max_err_vs_scipy']:.1e}"),
                     f"{e['compile_s']:.1f}" if "compile_s" in e else "-"])
    print_table(f"contact kernels (wheel_forces + sinkage solve), kernel on "
                f"{device.device_kind}, baselines on host CPU; medians, spread = IQR/median",
                ["candidate", "states", "states/s", "spread", "reps", "x NumPy", "x SciPy",
                 "err/load vs SciPy", "compile s"], rows)
    return res
