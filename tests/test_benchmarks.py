"""Smoke run of the benchmark suite (no timing is asserted, only the JSON shape)."""

import json
import os
import subprocess
import sys

import pytest
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow  # about 25 s: an acceptance check, run by `-m slow` and CI
def test_quick_run_writes_expected_json(tmp_path):
    out = tmp_path / "tmp.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    # contact + sweep cover the CLI, the JSON record and the subprocess worker;
    # the other benchmarks only add compile time here (see the census test).
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "benchmarks",
            "run",
            "--quick",
            "--only",
            "contact,sweep",
            "--sizes",
            "1000",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    run = json.loads(out.read_text())["runs"][-1]
    env_keys = {"date", "commit", "platform", "device_kind", "jax", "numpy"}
    assert env_keys <= set(run["environment"])
    contact = run["benchmarks"]["contact"]["candidates"]
    assert set(contact) == {
        "terrajax_f64",
        "terrajax_f64_reference",
        "terrajax_f32",
        "terrajax_f64_public",
        "terrajax_f32_public",
        "numpy_f64_default",
        "numpy_f64_reference",
        "scipy_pointwise_f64",
    }
    # The level-matched NumPy baseline met the default level on the SciPy subset.
    assert contact["numpy_f64_default"]["max_err_vs_scipy"] <= 1e-7
    for c in contact.values():
        assert {"median", "p25", "p75", "n"} <= set(c["timing"])
        assert c["states_per_s"] > 0
    assert contact["terrajax_f64"]["compile_s"] > 0
    assert contact["terrajax_f64"]["max_err_vs_scipy"] <= 1e-7
    assert contact["terrajax_f64_reference"]["max_err_vs_scipy"] <= 1e-10
    assert contact["terrajax_f32"]["dtype"] == "float32"
    # the public entry point computes in float64 (its parts too: the caller's x64)
    assert contact["terrajax_f64_public"]["max_err_vs_scipy"] <= 1e-7
    assert 1e-7 < contact["terrajax_f32_public"]["max_err_vs_scipy"] <= 1e-4  # float32
    (size,) = run["benchmarks"]["sweep"]["sizes"]
    assert size["size"] == 1000 and size["successful"] == 1000
    assert {"compile_s", "timing", "rss_peak_kb", "output_bytes", "ns_per_point"} <= set(size)

    p = subprocess.run(
        [sys.executable, "-m", "benchmarks", "plot", str(out), "--outdir", str(tmp_path / "plots")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert (tmp_path / "plots" / "contact.png").exists()
    assert (tmp_path / "plots" / "sweep.png").exists()


def test_op_census_counts_the_kernel_work():
    import jax
    import jax.numpy as jnp

    import terrajax as tj
    from benchmarks.bench_profile import _census, _while_trips
    from terrajax.kernels import wheel_forces as _wheel_forces

    soil, wheel = tj.soils.get("ishigami2006-regolith"), tj.Wheel(0.09, 0.11)
    one = [jnp.asarray(v) for v in (40.0, 0.3, 0.2)]
    nodes = tj.DEFAULT_NODES
    jaxpr = jax.make_jaxpr(lambda *a: _wheel_forces(soil, wheel, *a, tj.EARTH, nodes))(*one)
    # The solve's two loops (coarse F_z, then fine), counted by running them;
    # the fine one's count is the kernel's own num_steps.
    coarse, fine = _while_trips(jaxpr, *one)
    out = tj.jit(_wheel_forces, static_argnames="nodes")(soil, wheel, *one, tj.EARTH, nodes=nodes)
    assert fine == int(out.num_steps) >= 1 and coarse >= 1

    def census(coarse, fine):
        return _census(jaxpr.jaxpr, iter([coarse, fine]))

    def exps(c):  # XLA's exp and terrajax's polynomial one
        return c["exp"] + c["fast_exp"]

    base = census(1, 1)
    # Every fine evaluation takes two exponentials (stress and shear) at each of
    # the 8 x nodes points (4 rear, 4 front panels), a coarse one at 2 x nodes;
    # the final forces too.
    assert exps(base) >= 2 * 8 * nodes
    assert exps(census(1, 2)) - exps(base) >= 2 * 8 * nodes
    assert 2 * 2 * nodes <= exps(census(2, 1)) - exps(base) < 2 * 8 * nodes
    assert census(1, 2)["fast_exp"] - base["fast_exp"] >= 2 * 8 * nodes  # F_z's are polynomial
    # The per-node trigonometry is polynomial: what remains of sin/cos/log is
    # per state (angles, moduli), far below one call per node.
    c3 = census(3, 3)
    assert c3["sin"] + c3["cos"] + c3["log"] < 8 * nodes


def test_pass_census_splits_nodes_from_states():
    """Per quadrature node, each F_z pass takes two exponentials (the stress law, the
    Janosi factor of j_x), the four-force pass three (and j_y's); no sin, cos or log
    is left per node; the one division per node is the four-force pass's shared
    Janosi factor (`terrajax._laws.shear_factor`, divided by its sign on purpose);
    and the split adds back up to the counted total."""
    from benchmarks.bench_profile import PASSES, pass_census

    passes = pass_census((6, 8))
    for name, n_exp, n_div in (
        ("one coarse F_z", 2, 0),
        ("the fine F_z", 2, 0),
        ("the four forces", 3, 1),
    ):
        per_node, per_state = passes[name]["per_node"], passes[name]["per_state"]
        assert per_node["exp"] + per_node["fast_exp"] == n_exp, name
        assert per_node["sin"] + per_node["cos"] + per_node["log"] == 0, name
        assert per_node["div"] == n_div, name
        total = sum(per_state.values()) + sum(per_node.values()) * 8 * PASSES[name][1]
        assert total == sum(passes[name]["total"].values()), name
