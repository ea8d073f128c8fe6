"""One sweep size in a fresh process, so its peak memory is its own.

``python -m benchmarks._sweep_worker --size N --dtype float64 --chunk 4096
[--repeats 3] [--devices D]`` times `tj.sweep` (since session 13: before, the
compiled `kernels.sweep_grid` alone, which runs as one call) and prints one
JSON line: compile time (the first call less a later one), run-time
summary, and memory: the process RSS high-water mark (VmHWM, which includes
everything the process ever touched: Python, JAX, XLA, compiled code) and,
where the backend reports them (GPU), the device allocator's peak bytes.
The RSS before the first sweep call is also given, so the growth due to the
sweep itself is separated from the import/compile footprint.
"""

from __future__ import annotations

import argparse
import json
import sys


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return -1


def _reset_hwm() -> bool:
    """Reset VmHWM to the current RSS (Linux: "5" > /proc/self/clear_refs)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def grid_axes(size: int) -> tuple[int, int, int]:
    """(n_load, n_slip, n_slip_angle) with product `size`, as square as practical."""
    nb = 10 if size % 10 == 0 and size >= 1000 else 1
    rest = size // nb
    ns = 1
    for d in range(int(rest**0.5), 0, -1):
        if rest % d == 0:
            ns = d
            break
    return rest // ns, ns, nb


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, required=True)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    ap.add_argument("--chunk", type=int, default=None, help="default: tj.CHUNK_STATES")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--devices", type=int, default=None)
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", args.dtype == "float64")
    import jax.numpy as jnp
    import numpy as np

    import terrajax as tj

    from ._common import summarize, timed

    soil, wheel = tj.soils.get("ishigami2006-regolith"), tj.Wheel(0.09, 0.11)
    nl, ns, nb = grid_axes(args.size)
    coords = dict(
        load=np.linspace(10.0, 80.0, nl),
        slip=np.linspace(-0.9, 0.9, ns),
        slip_angle=np.linspace(0.0, np.deg2rad(30.0), nb),
    )
    ndev = jax.local_device_count() if args.devices is None else args.devices
    chunk = int(max(1, min(args.chunk or tj.CHUNK_STATES, -(-args.size // ndev))))
    dtype = jnp.result_type(float)
    rss_before_kb = _status_kb("VmRSS")

    def public():
        # tj.sweep itself: validation and, on a CPU with several cores, parts of the
        # grid on threads (`tj.set_batch_threads`); the grid's point count decides
        # the compile tier, so a grid above 4096 points compiles for throughput.
        r = tj.sweep(soil, wheel, **coords, chunk=chunk, devices=ndev)
        return jax.block_until_ready((r.drawbar_pull, r.side_force, r.torque, r.sinkage, r.status))

    first_s, out = timed(public)  # compiles
    del out
    rss_compiled_kb = _status_kb("VmRSS")
    hwm_compile_kb = _status_kb("VmHWM")
    hwm_reset = _reset_hwm()  # so that VmHWM below is the sweep's peak, not XLA's
    times = []
    out = None
    for _ in range(max(1, args.repeats)):
        del out  # free the previous result first: peak = one output, not two
        t, out = timed(public)
        times.append(t)
    t_compile = max(first_s - float(np.median(times)), 0.0)
    status = np.asarray(out[-1])
    out_bytes = sum(int(o.size) * o.dtype.itemsize for o in out)
    mem = {}
    try:
        stats = jax.devices()[0].memory_stats() or {}
        mem = {
            k: int(stats[k])
            for k in ("peak_bytes_in_use", "bytes_in_use", "bytes_limit")
            if k in stats
        }
    except Exception:  # noqa: BLE001 -- backends without memory_stats
        pass
    res = dict(
        size=args.size,
        grid=[nl, ns, nb],
        dtype=str(dtype),
        chunk=chunk,
        devices=ndev,
        platform=jax.devices()[0].platform,
        device_kind=jax.devices()[0].device_kind,
        compile_s=t_compile,
        first_call_s=first_s,
        timing=summarize(times),
        points_per_s=args.size / float(np.median(times)),
        ns_per_point=float(np.median(times)) / args.size * 1e9,
        successful=int(np.sum(status == 0)),
        output_bytes=out_bytes,
        rss_before_kb=rss_before_kb,
        rss_after_compile_kb=rss_compiled_kb,
        rss_peak_kb=_status_kb("VmHWM"),
        rss_peak_during_compile_kb=hwm_compile_kb,
        hwm_reset_after_compile=hwm_reset,
        device_memory=mem,
    )
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
