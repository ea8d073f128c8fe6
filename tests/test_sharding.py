"""Sharded sweeps: tj.sweep(devices=4) equals the single-device run.

XLA_FLAGS=--xla_force_host_platform_device_count=4 must be set before jax is
imported, so the comparison runs in a subprocess with that environment.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import terrajax as tj

ROOT = Path(__file__).resolve().parent.parent

_SCRIPT = r"""
import json
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import pytest
import terrajax as tj

assert jax.local_device_count() == 4, jax.devices()
soil, wheel = tj.soils.get("ishigami2006-regolith"), tj.Wheel(0.09, 0.11)
# 5 x 7 x 3 = 105 points: not a multiple of 4 devices x chunk, so padding is exercised.
kw = dict(load=np.linspace(20.0, 80.0, 5), slip=np.linspace(-0.9, 0.9, 7),
          slip_angle=np.deg2rad([0.0, 10.0, 25.0]), chunk=8)
one = tj.sweep(soil, wheel, devices=1, **kw)
four = tj.sweep(soil, wheel, devices=4, **kw)
default = tj.sweep(soil, wheel, **kw)  # devices=None: all local devices
out = {}
for name, s in (("one", one), ("four", four), ("default", default)):
    out[name] = {k: np.asarray(getattr(s, k)).tolist()
                 for k in ("drawbar_pull", "side_force", "torque", "sinkage", "status")}
out["num_shards"] = len(four.drawbar_pull.sharding.device_set)
print(json.dumps(out))
"""


def _run_4_devices():
    env = dict(
        os.environ,
        # The suite's own flags (conftest) and 4 host devices.
        XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4",
        JAX_PLATFORMS="cpu",
        PYTHONPATH=str(ROOT),
    )
    p = subprocess.run(
        [sys.executable, "-c", _SCRIPT],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-4000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_sweep_sharded_over_4_devices_matches_single_device():
    out = _run_4_devices()
    assert out["num_shards"] == 4
    for name in ("four", "default"):
        np.testing.assert_array_equal(out[name]["status"], out["one"]["status"])
        # Sinkages and forces agree to rounding (XLA may vectorise the
        # per-device programs differently, reordering the quadrature sums, the
        # solve's F_z included): 1e-12 relative.
        for key in ("sinkage", "drawbar_pull", "side_force", "torque"):
            a, b = np.asarray(out[name][key]), np.asarray(out["one"][key])
            np.testing.assert_allclose(
                a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)), err_msg=f"{name} {key}"
            )
    assert np.all(np.asarray(out["one"]["status"]) == tj.RESULTS.successful)


def test_too_many_devices_is_a_clear_error():
    import pytest

    soil, wheel = tj.soils.get("ishigami2006-regolith"), tj.Wheel(0.09, 0.11)
    with pytest.raises(ValueError, match="local devices"):
        tj.sweep(soil, wheel, load=[40.0], slip=[0.1, 0.2], slip_angle=[0.0], devices=64)


def test_process_slice_partitions_an_axis():
    values = np.linspace(10.0, 80.0, 11)
    parts = [tj.process_slice(values, i, 3) for i in range(3)]
    np.testing.assert_array_equal(np.concatenate(parts), values)
    assert sorted(len(p) for p in parts) == [3, 4, 4]
    np.testing.assert_array_equal(tj.process_slice(values), values)  # one process


_FIT_SCRIPT = r"""
import json, warnings
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import pytest
import fitting, terrajax as tj

warnings.simplefilter("ignore")
assert jax.local_device_count() == 4
true = tj.soils.get("ishigami2006-regolith")
logs = [fitting.synthesize(true, tj.Wheel(0.09, 0.11), [0.1, 0.3, 0.6], np.radians([0.0, 15.0]),
                           [40.0, 70.0], noise=0.02, seed=k) for k in range(5)]
kw = dict(initial=true, free=("c", "phi", "kphi", "kx0", "ky0"), fixed={"kc": 0.0},
          starts=1, max_iter=30, nodes=8)
one = fitting.fit_soil_batch(logs, devices=1, **kw)
four = fitting.fit_soil_batch(logs, devices=4, **kw)
print(json.dumps({"one": [r.values for r in one], "four": [r.values for r in four]}))
"""


@pytest.mark.slow
def test_batch_fit_sharded_over_4_devices_matches_single_device():
    env = dict(
        os.environ,
        # The suite's own flags (conftest) and 4 host devices.
        XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4",
        JAX_PLATFORMS="cpu",
        PYTHONPATH=str(ROOT),
    )
    p = subprocess.run(
        [sys.executable, "-c", _FIT_SCRIPT],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert p.returncode == 0, p.stderr[-4000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert len(out["four"]) == 5  # 5 logs on 4 devices: padding dropped
    for one, four in zip(out["one"], out["four"]):
        for name, value in one.items():
            assert four[name] == pytest.approx(value, rel=1e-9), name
