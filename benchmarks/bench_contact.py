"""Contact kernel benchmark: wheel forces with the sinkage solve, states/s.

Candidates, timed interleaved in one process on the same random states:

* terrajax `kernels.wheel_forces` (jitted, validation-free) in float64 at the
  default level (`tj.DEFAULT_NODES`, contract 1e-7 of the load), float64 at
  the reference grade (`tj.REFERENCE_NODES`, 1e-10) and float32 (default
  level), on the default JAX device;
* `benchmarks.baselines.numpy_wheel_forces`: straightforward vectorised
  NumPy (4 panels, Illinois sinkage solve; host CPU) twice: with the node
  count chosen in this run as the smallest that meets the default level's
  1e-7 on the SciPy subset ("numpy_f64_default"), and with its own default
  of 22 nodes (reference grade, "numpy_f64_reference");
* `benchmarks.baseline_scipy.scipy_wheel_forces_pointwise`: per-state Python loop
  over scipy quad (epsrel 1e-10) + brentq (host CPU), on a subset.

Accuracy: the SciPy results on the subset are the reference; each candidate
reports max over F_x, F_y, F_z, T/r of |value - reference| / load there.
Core scaling: the float64 kernel (one compiled call) and the public
`tj.wheel_forces` (a large batch in one part per usable core) are also timed
in two subprocesses, pinned to one core (`taskset -c 0`) and unpinned.

Run alone: ``PYTHONPATH=. python3 -m benchmarks run --only contact``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np

from ._common import ROOT, block, interleaved, print_table, timed

RADIUS, WIDTH = 0.09, 0.11  # m, the Ishigami (2006) test wheel
SOIL = "ishigami2006-regolith"
#: Node counts tried for the level-matched NumPy baseline, smallest first.
NUMPY_NODES = (6, 8, 10, 12, 14, 16, 18, 22)


def states(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random in-domain states: load 10-80 N, slip [-0.9, 0.9], |beta| <= 30 deg."""
    rng = np.random.default_rng(seed)
    return dict(
        load=rng.uniform(10.0, 80.0, n),
        slip=rng.uniform(-0.9, 0.9, n),
        slip_angle=rng.uniform(-np.deg2rad(30.0), np.deg2rad(30.0), n),
    )


def _error(out: dict, ref: dict, load: np.ndarray) -> float:
    """max |value - reference| / load over F_x, F_y, F_z, T/r (NaN-safe)."""
    errs = []
    for key, scale in (
        ("drawbar_pull", 1.0),
        ("side_force", 1.0),
        ("normal_force", 1.0),
        ("torque", 1.0 / RADIUS),
    ):
        d = np.abs(np.asarray(out[key], float) - ref[key]) * scale / load
        errs.append(np.max(np.where(np.isfinite(d), d, np.inf)))
    return float(max(errs))


def _core_scaling(n: int, repeats: int) -> dict:
    """states/s of the f64 kernel in a subprocess on one core and on all cores."""
    out = {}
    cmd = [sys.executable, "-m", "benchmarks._contact_worker", str(n), str(repeats)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for name, prefix in (("one_core", ["taskset", "-c", "0"]), ("all_cores", [])):
        if prefix and shutil.which("taskset") is None:
            continue
        run = subprocess.run(prefix + cmd, capture_output=True, text=True, cwd=ROOT, env=env)
        if run.returncode == 0:
            out[name] = json.loads(run.stdout.strip().splitlines()[-1])
        else:
            out[name] = {"error": run.stderr[-500:]}
    rates = [out.get(k, {}).get("states_per_s") for k in ("one_core", "all_cores")]
    if all(rates):
        out["speedup"] = rates[1] / rates[0]
    public = [out.get(k, {}).get("public_states_per_s") for k in ("one_core", "all_cores")]
    if all(public):
        out["public_speedup"] = public[1] / public[0]
    out["cores"] = os.cpu_count()
    return out


def run(
    quick: bool = False,
    budget_s: float = 120.0,
    n_states: int | None = None,
    n_scipy: int | None = None,
    n_numpy: int | None = None,
) -> dict:
    """Measure states/s of the JAX kernel (f64 both levels, f32) and the baselines.

    Args:
        quick: small sizes, few repeats (smoke run).
        budget_s: rough wall-time budget for the timed rounds, s.
        n_states: states per batch (default 65536, quick 256).
        n_scipy: states for the per-point SciPy baseline (default 16, quick 2).
        n_numpy: states for the NumPy baselines (default min(n_states, 8192):
            their rate is flat in the batch size past a few thousand states).

    Returns:
        JSON-ready dict: per candidate the timing summary (s per batch),
        states/s, compile time, accuracy vs SciPy; ratios; core scaling.
    """
    import jax
    import jax.numpy as jnp

    import terrajax as tj

    from .baseline_scipy import scipy_wheel_forces_pointwise
    from .baselines import numpy_wheel_forces

    n = n_states or (256 if quick else 65536)
    n_sp = n_scipy or (2 if quick else 16)
    repeats = 3 if quick else 9
    soil, wheel = tj.soils.get(SOIL), tj.Wheel(RADIUS, WIDTH)
    soil_dict = {k: float(v) for k, v in soil.as_dict().items()}
    n_np = n_numpy or min(n, 8192)
    st = states(n)
    st_np = {k: v[:n_np] for k, v in st.items()}
    sub = {k: v[:n_sp] for k, v in st.items()}
    kernel = tj.jit(tj.kernels.wheel_forces, static_argnames="nodes")
    device = jax.devices()[0]
    levels = {
        "terrajax_f64": ("float64", tj.DEFAULT_NODES),
        "terrajax_f64_reference": ("float64", tj.REFERENCE_NODES),
        "terrajax_f32": ("float32", tj.DEFAULT_NODES),
    }

    with jax.enable_x64(True):
        ref = scipy_wheel_forces_pointwise(
            soil_dict, RADIUS, WIDTH, sub["load"], sub["slip"], sub["slip_angle"]
        )

        def numpy_error(nodes):
            o = numpy_wheel_forces(
                soil_dict, RADIUS, WIDTH, sub["load"], sub["slip"], sub["slip_angle"], nodes=nodes
            )
            return _error({k: np.asarray(o[k]) for k in ref}, ref, sub["load"])

        numpy_errors = {}
        for nodes in NUMPY_NODES:
            numpy_errors[nodes] = numpy_error(nodes)
            if numpy_errors[nodes] <= 1e-7:
                break
        numpy_nodes = nodes
        compiled, args = {}, {}
        for name, (dt, nodes) in levels.items():
            a = tuple(
                jax.device_put(jnp.asarray(st[k], dt), device)
                for k in ("load", "slip", "slip_angle")
            )
            args[name] = a
            t, c = timed(lambda: kernel.lower(soil, wheel, *a, 9.80665, nodes=nodes).compile())
            compiled[name] = (c, t)

        def jax_call(name):
            c, a = compiled[name][0], args[name]
            return lambda: block(c(soil, wheel, *a, 9.80665))

        cands = {name: jax_call(name) for name in levels}
        # The public entry point on host arrays: validation, shape buckets and, for
        # a large batch, one part per usable core (`tj.set_batch_threads`).
        st_host = tuple(np.asarray(st[k]) for k in ("load", "slip", "slip_angle"))
        st_host32 = tuple(a.astype(np.float32) for a in st_host)
        for host in (st_host, st_host32):
            block(tj.wheel_forces(soil, wheel, *host, throw=False))  # compile
        cands["terrajax_f64_public"] = lambda: block(
            tj.wheel_forces(soil, wheel, *st_host, throw=False)
        )
        cands["terrajax_f32_public"] = lambda: block(
            tj.wheel_forces(soil, wheel, *st_host32, throw=False)
        )
        cands.update(
            {
                "numpy_f64_default": lambda: numpy_wheel_forces(
                    soil_dict,
                    RADIUS,
                    WIDTH,
                    st_np["load"],
                    st_np["slip"],
                    st_np["slip_angle"],
                    nodes=numpy_nodes,
                ),
                "numpy_f64_reference": lambda: numpy_wheel_forces(
                    soil_dict, RADIUS, WIDTH, st_np["load"], st_np["slip"], st_np["slip_angle"]
                ),
                "scipy_pointwise_f64": lambda: scipy_wheel_forces_pointwise(
                    soil_dict, RADIUS, WIDTH, sub["load"], sub["slip"], sub["slip_angle"]
                ),
            }
        )
        for fn in cands.values():  # warm-up (caches, first-touch)
            fn()
        timing = interleaved(cands, repeats, budget_s=budget_s)

        outs = {name: compiled[name][0](soil, wheel, *args[name], 9.80665) for name in levels}
        outs["terrajax_f64_public"] = tj.wheel_forces(soil, wheel, *st_host, throw=False)
        outs["terrajax_f32_public"] = tj.wheel_forces(soil, wheel, *st_host32, throw=False)
        steps = {k: float(np.mean(np.asarray(o.num_steps))) for k, o in outs.items()}
        ok = {k: int(np.sum(np.asarray(o.status) == 0)) for k, o in outs.items()}
        outs = {
            k: {f: np.asarray(getattr(o, f), float)[:n_sp] for f in ref} for k, o in outs.items()
        }
        for name, nodes in (("numpy_f64_default", numpy_nodes), ("numpy_f64_reference", None)):
            kw = {} if nodes is None else {"nodes": nodes}
            o = numpy_wheel_forces(
                soil_dict, RADIUS, WIDTH, sub["load"], sub["slip"], sub["slip_angle"], **kw
            )
            outs[name] = {k: np.asarray(o[k])[:n_sp] for k in ref}
    # Two more processes, each compiling the kernel: not in a smoke run.
    scaling = {"skipped": "quick run"} if quick else _core_scaling(n, 7)

    sizes = dict(
        {k: n for k in levels},
        terrajax_f64_public=n,
        terrajax_f32_public=n,
        numpy_f64_default=n_np,
        numpy_f64_reference=n_np,
        scipy_pointwise_f64=n_sp,
    )
    res = {
        "n_states": n,
        "n_numpy": n_np,
        "n_scipy": n_sp,
        "soil": SOIL,
        "wheel": [RADIUS, WIDTH],
        "nodes_per_panel": tj.DEFAULT_NODES,
        "reference_nodes_per_panel": tj.REFERENCE_NODES,
        "panels": 7,
        "numpy_nodes_default_level": numpy_nodes,
        "numpy_error_by_nodes": {str(k): v for k, v in numpy_errors.items()},
        "kernel_device": str(device.device_kind),
        "baseline_device": "host CPU",
        "newton_steps_mean": steps,
        "successful_states": ok,
        "core_scaling": scaling,
        "candidates": {},
    }
    for name, s in timing.items():
        entry = dict(
            timing=s,
            states=sizes[name],
            states_per_s=sizes[name] / s["median"],
            states_per_s_iqr=[sizes[name] / s["p75"], sizes[name] / s["p25"]],
            # The SciPy baseline is the reference itself (epsrel 1e-10).
            max_err_vs_scipy=(_error(outs[name], ref, sub["load"]) if name in outs else None),
        )
        if name in compiled:
            entry["compile_s"] = compiled[name][1]
            entry["dtype"], entry["nodes"] = levels[name]
        res["candidates"][name] = entry
    c = res["candidates"]
    for name in (*levels, "terrajax_f64_public", "terrajax_f32_public"):
        # Against the NumPy baseline of the same level (float32 at the default).
        base = "numpy_f64_reference" if name.endswith("reference") else "numpy_f64_default"
        c[name]["x_numpy"] = c[name]["states_per_s"] / c[base]["states_per_s"]
        c[name]["x_numpy_baseline"] = base
        c[name]["x_scipy"] = c[name]["states_per_s"] / c["scipy_pointwise_f64"]["states_per_s"]

    rows = []
    for name, e in c.items():
        s = e["timing"]
        rows.append(
            [
                name,
                e["states"],
                f"{e['states_per_s']:.4g}",
                f"{s['rel_iqr'] * 100:.0f}%",
                s["n"],
                f"{e.get('x_numpy', float('nan')):.3g}",
                f"{e.get('x_scipy', float('nan')):.3g}",
                ("reference" if e["max_err_vs_scipy"] is None else f"{e['max_err_vs_scipy']:.1e}"),
                f"{e['compile_s']:.1f}" if "compile_s" in e else "-",
            ]
        )
    print_table(
        f"contact kernels (wheel_forces + sinkage solve), kernel on "
        f"{device.device_kind}, baselines on host CPU; medians, spread = IQR/median; "
        f"NumPy at the default level uses {numpy_nodes} nodes/panel",
        [
            "candidate",
            "states",
            "states/s",
            "spread",
            "reps",
            "x NumPy (same level)",
            "x SciPy",
            "err/load vs SciPy",
            "compile s",
        ],
        rows,
    )
    if "speedup" in scaling:
        print(
            f"  core scaling (float64, {n} states): one compiled call, one core "
            f"{scaling['one_core']['states_per_s']:.4g} states/s, all {scaling['cores']} "
            f"{scaling['all_cores']['states_per_s']:.4g} states/s: {scaling['speedup']:.2f}x"
        )
    if "public_speedup" in scaling:
        print(
            f"  core scaling (float64, {n} states): tj.wheel_forces, one core "
            f"{scaling['one_core']['public_states_per_s']:.4g} states/s, all "
            f"{scaling['cores']} {scaling['all_cores']['public_states_per_s']:.4g} states/s: "
            f"{scaling['public_speedup']:.2f}x"
        )
    return res
