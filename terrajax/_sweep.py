"""Grid sweeps of the single-wheel model: load x slip x slip angle (x slope).

A sweep is one compiled call, or on one device, eagerly, parts of
at most `PART_POINTS` points run from one thread per usable core (`terrajax._threads`)
and written into the outputs in place. The grid is never materialised: each
chunk of flat indices is unravelled into coordinates inside the kernel, so
the memory beyond the output is one chunk's working set per part in flight,
whatever the grid size. With several devices the flat index range is sharded
over them (see `devices`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._contact import DEFAULT_NODES
from ._jit import is_top_level, jit
from ._validation import check_domain, validate_state
from ._distributed import local_mesh
from ._gravity import EARTH
from ._params import Soil, Wheel, is_concrete
from ._blocks import CHUNK_STATES, recompute_in_reverse
from ._wheel_forces import unchecked_wheel_forces as _wheel_forces
from ._threads import batch_threads, in_threads

__all__ = ["Sweep", "sweep"]

OUTPUTS = ("drawbar_pull", "side_force", "torque", "sinkage", "status")


class Sweep(NamedTuple):
    """Labelled result of `sweep`.

    Attributes:
        dims: Axis names, in order, e.g. ("load", "slip", "slip_angle").
        coords: Coordinate arrays, one per dim (N, -, rad, rad).
        drawbar_pull, side_force, torque, sinkage: arrays of shape
            `tuple(len(coords[d]) for d in dims)` (N, N, N*m, m).
        status: int32 `RESULTS` code per grid point.
    """

    dims: tuple[str, ...]
    coords: dict[str, np.ndarray]
    drawbar_pull: jax.Array
    side_force: jax.Array
    torque: jax.Array
    sinkage: jax.Array
    status: jax.Array

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(self.coords[d]) for d in self.dims)

    def normal_load(self) -> np.ndarray:
        """Normal load at every grid point, N (load * cos(slope) with a slope axis)."""
        grids = np.meshgrid(*(self.coords[d] for d in self.dims), indexing="ij")
        named = dict(zip(self.dims, grids))
        return named["load"] * np.cos(named.get("slope", 0.0))


_POINTS = jax.sharding.PartitionSpec("points")


def _points_mesh(num_devices: int) -> jax.sharding.Mesh:
    return local_mesh(num_devices, "points")


def _point_forces(soil, wheel, gravity, axes, nodes):
    """index -> the outputs at flat grid point `index` (clipped to the last point)."""
    sizes = tuple(int(a.shape[0]) for a in axes)
    total = int(np.prod(sizes))

    def point(index):
        idx = jnp.unravel_index(jnp.minimum(index, total - 1), sizes)
        vals = [a[i] for a, i in zip(axes, idx)]
        load, slip, slip_angle = vals[0], vals[1], vals[2]
        if len(vals) == 4:  # slope: only the normal component loads the wheel
            load = load * jnp.cos(vals[3])
        f = _wheel_forces(soil, wheel, load, slip, slip_angle, gravity, nodes)
        return tuple(getattr(f, k) for k in OUTPUTS)

    return point


def _sweep_flat(soil, wheel, gravity, axes, *, chunk, nodes, num_devices):
    """Wheel forces on the outer product of `axes`, unvalidated (`terrajax.kernels.sweep_grid`).

    Args:
        soil, wheel: `Soil`, `Wheel` (scalar fields).
        gravity: m/s^2.
        axes: 1-D arrays (load N, slip -, slip angle rad[, slope rad]).
        chunk: Grid points per vectorised chunk (static).
        nodes: Gauss-Legendre nodes per panel (static).
        num_devices: Local devices to shard the points over (static).

    Returns:
        (drawbar_pull, side_force, torque, sinkage, status), each of shape
        ``tuple(len(a) for a in axes)``.
    """
    sizes = tuple(int(a.shape[0]) for a in axes)
    total = int(np.prod(sizes))
    padded = -(-total // (chunk * num_devices)) * chunk * num_devices
    point = _point_forces(soil, wheel, gravity, axes, nodes)

    if num_devices == 1:
        blocks = _blocks_in_place(recompute_in_reverse(jax.vmap(point)), total, min(chunk, total))
        return tuple(o.reshape(sizes) for o in blocks)

    def run(indices):
        return jax.lax.map(recompute_in_reverse(jax.vmap(point)), indices.reshape(-1, chunk))

    # check_vma=False: the kernel's while_loop starts from fresh (unvarying)
    # constants, which the varying-manual-axes check rejects; the shards
    # never communicate, so there is nothing for that check to protect.
    run = jax.shard_map(
        run,
        mesh=_points_mesh(num_devices),
        in_specs=_POINTS,
        out_specs=_POINTS,
        check_vma=False,
    )
    out = run(jnp.arange(padded, dtype=jnp.int32))
    return tuple(o.reshape(-1)[:total].reshape(sizes) for o in out)


def _sweep_part(soil, wheel, gravity, axes, start, *, count, chunk, nodes):
    """Flat grid points start .. start + count - 1 (start traced): (count,) outputs."""
    point = _point_forces(soil, wheel, gravity, axes, nodes)
    return _blocks_in_place(jax.vmap(lambda i: point(start + i)), count, min(chunk, count))


_sweep_part_jit = jit(_sweep_part, static_argnames=("count", "chunk", "nodes"))


@functools.partial(jax.jit, donate_argnums=0)
def _write_part(outs, part, start):
    # Donated: the grid's outputs are updated in place, not copied per part.
    return tuple(jax.lax.dynamic_update_slice(o, p, (start,)) for o, p in zip(outs, part))


@functools.partial(jax.jit, static_argnums=1, donate_argnums=0)
def _reshape_donated(outs, sizes):
    # Donated: the grid's shape without a second copy of its outputs.
    return tuple(o.reshape(sizes) for o in outs)


#: Chunks per part of a sweep run in parts, at least (its parts always compile
#: for throughput: `_sweep_part_jit` has no latency tier).
MIN_PART_CHUNKS = 2
#: Points per part of a sweep run in parts, at most (rounded to whole chunks):
#: memory beyond the output is the parts in flight, one per thread (about
#: 10 MiB each in float64).
PART_POINTS = 1 << 18


def _sweep_in_parts(soil, wheel, gravity, axes, chunk, nodes, threads):
    """`_sweep_flat` on one device as parts of whole chunks, `threads` at a time.

    Parts are equal (one compilation); the last one ends at the last point,
    recomputing a few points of the one before (identical values). Each part
    is written into the grid's outputs in place as it arrives.
    """
    sizes = tuple(int(a.shape[0]) for a in axes)
    total = int(np.prod(sizes))
    # A multiple of `threads` parts (no thread idle at the end), each whole chunks
    # and at most about PART_POINTS points.
    rounds = -(-total // (threads * PART_POINTS))
    count = -(-total // (threads * rounds * chunk)) * chunk
    starts = list(range(0, total - count, count)) + [total - count]
    dtype = jnp.result_type(*axes)
    outs = tuple(jnp.zeros((total,), jnp.int32 if k == "status" else dtype) for k in OUTPUTS)
    parts = in_threads(
        lambda start: _sweep_part_jit(
            soil, wheel, gravity, axes, np.int32(start), count=count, chunk=chunk, nodes=nodes
        ),
        starts,
        threads,
    )
    for start, part in zip(starts, parts):
        outs = _write_part(outs, part, np.int32(start))
    return _reshape_donated(outs, sizes)


def _blocks_in_place(fn, total, chunk):
    """fn over flat indices 0..total-1 in blocks of `chunk`, written into (total,) outputs.

    A `fori_loop` updates preallocated outputs in place (no (blocks, chunk)
    stack to slice, no index array), so the memory beyond the output is one
    block's working set. The last block is shifted back to end at `total`:
    it recomputes a few points of the previous block (identical values)
    instead of padding.
    """
    blocks = -(-total // chunk)
    base = jnp.arange(chunk, dtype=jnp.int32)
    shapes = jax.eval_shape(fn, base)
    init = tuple(jnp.zeros((total,), s.dtype) for s in shapes)

    def body(b, outs):
        start = jnp.minimum(b * chunk, total - chunk)
        vals = fn(start + base)
        return tuple(jax.lax.dynamic_update_slice(o, v, (start,)) for o, v in zip(outs, vals))

    return jax.lax.fori_loop(0, blocks, body, init)


def _grid_points(args, kwargs) -> int:
    """Points of the grid a `_sweep_flat` call evaluates (its axes' lengths multiplied)."""
    axes = args[3] if len(args) > 3 else kwargs["axes"]
    return int(np.prod([np.shape(a)[0] for a in axes]))


#: Latency-bound by the grid's size, not by its axes' (a 1e6-point grid has
#: axes of 1000 points): small grids compile fast, large ones run fast.
_sweep_jit = jit(
    _sweep_flat,
    latency_bound=True,
    work=_grid_points,
    static_argnames=("chunk", "nodes", "num_devices"),
)


def sweep(
    soil: Soil,
    wheel: Wheel,
    *,
    load,
    slip,
    slip_angle,
    slope=None,
    gravity=EARTH,
    chunk: int = CHUNK_STATES,
    nodes: int = DEFAULT_NODES,
    devices: int | None = None,
) -> Sweep:
    """Evaluate `wheel_forces` on the outer product of 1-D coordinate arrays.

    Args:
        soil: `Soil` (scalar fields).
        wheel: `Wheel` (scalar fields).
        load: 1-D array of wheel loads, N (> 0). With `slope`, this is the
            weight on the wheel and the normal load is load*cos(slope).
        slip: 1-D array of slip ratios in [-1, 1].
        slip_angle: 1-D array of slip angles, rad.
        slope: optional 1-D array of slope angles, rad, in [0, pi/2).
        gravity: m/s^2.
        chunk: grid points per vectorised chunk (memory beyond the output is
            proportional to it, not to the grid).
        nodes: Gauss-Legendre nodes per panel.
        devices: number of local devices to shard the grid over (default:
            all of them). Results equal the single-device run to rounding (1e-12 relative, tested).

    Returns:
        `Sweep` with dims ("load", "slip", "slip_angle"[, "slope"]). Points
        whose solve failed carry their `status` (nothing is raised here).
    """
    coords = {"load": load, "slip": slip, "slip_angle": slip_angle}
    if slope is not None:
        coords["slope"] = slope
    coords = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in coords.items()}
    for k, v in coords.items():
        if v.ndim != 1 or v.size == 0:
            raise ValueError(
                f"sweep coordinate {k!r} must be a non-empty 1-D array, got shape {v.shape}"
            )
    check_domain("load", coords["load"], lambda v: v > 0, "> 0 N")
    if slope is not None:
        check_domain(
            "slope", coords["slope"], lambda v: (v >= 0) & (v < np.pi / 2), "in [0, pi/2) rad"
        )
    validate_state(soil, wheel, coords["slip"], coords["slip_angle"], gravity)
    num_devices = jax.local_device_count() if devices is None else int(devices)
    dtype = jnp.result_type(float)
    axes = tuple(jnp.asarray(v, dtype) for v in coords.values())
    total = int(np.prod([a.shape[0] for a in axes]))
    chunk = int(max(1, min(chunk, -(-total // num_devices))))
    threads = batch_threads()
    if (
        num_devices == 1
        and threads > 1
        and total >= threads * MIN_PART_CHUNKS * chunk
        and is_top_level()
        and is_concrete((soil, wheel, gravity))
    ):
        out = _sweep_in_parts(soil, wheel, gravity, axes, chunk, nodes, threads)
    else:
        out = _sweep_jit(
            soil, wheel, gravity, axes, chunk=chunk, nodes=nodes, num_devices=num_devices
        )
    return Sweep(tuple(coords), coords, *out)
