"""Where the contact kernel's time goes: op counts x measured op costs.

Two measurements, combined:

1. Micro-benchmark: ns per element of each XLA elementwise op the kernel
   uses (sin, cos, exp, log, ...) on this device, float64 and float32, on a
   2**20-element array (jitted, timed interleaved, median).
2. Op census: the jaxpr of `_wheel_forces` for one state is walked and the
   elements produced by every primitive are counted, loop bodies multiplied
   by their trip count (scan: its length; the secant `while_loop`: the
   measured number of iterations). This gives the transcendental work per
   state exactly as XLA is asked to do it (XLA may fuse, not remove, it).

The product (sum over ops of count x ns) is a lower bound for the kernel's
ns/state from transcendentals alone, to set against the measured ns/state
of the contact benchmark.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from ._common import block, interleaved, print_table

#: Primitives timed by the micro-benchmark (others are counted as "cheap").
COSTLY = (
    "sin",
    "cos",
    "tan",
    "exp",
    "log",
    "expm1",
    "log1p",
    "asin",
    "acos",
    "atan2",
    "pow",
    "sqrt",
    "div",
    "sign",
    "fast_exp",
)


def _micro(dtype: str, n: int, repeats: int) -> dict[str, float]:
    import jax
    import jax.numpy as jnp

    from terrajax.kernels import fast_exp

    x = jnp.asarray(np.random.default_rng(0).uniform(0.05, 0.95, n), dtype)
    y = x[::-1] + 0.5
    ops = {
        "sin": jnp.sin,
        "cos": jnp.cos,
        "tan": jnp.tan,
        "exp": jnp.exp,
        "log": jnp.log,
        "expm1": jnp.expm1,
        "log1p": jnp.log1p,
        "asin": jnp.arcsin,
        "acos": jnp.arccos,
        "atan2": lambda v: jnp.arctan2(v, y),
        "pow": lambda v: v**y,
        "sqrt": jnp.sqrt,
        "div": lambda v: v / y,
        "sign": jnp.sign,
        "fast_exp": lambda v: fast_exp(v, False),  # terrajax's, at the default level
        "mul_add (reference)": lambda v: v * y + 1.0,
        "fused mul_add x32": _fused_chain(y),
    }
    fns = {k: jax.jit(f) for k, f in ops.items()}
    for f in fns.values():
        block(f(x))
    t = interleaved({k: (lambda f=f: block(f(x))) for k, f in fns.items()}, repeats)
    out = {k: v["median"] / n * 1e9 for k, v in t.items()}
    out["fused mul_add x32"] /= 32  # per mul-add inside one fusion
    return out


def _fused_chain(y):
    """32 dependent mul-adds per element, one XLA fusion: the cost of cheap
    arithmetic when it is fused (no memory traffic per op)."""

    def f(v):
        for _ in range(32):
            v = v * y + 0.5
        return v

    return f


#: Primitives that call a jaxpr which `_while_trips` enters.
CALLS = ("jit", "pjit", "closed_call", "custom_jvp_call", "custom_vjp_call", "checkpoint", "remat")


def _one_trip(eqn) -> bool:
    """A loop of terrajax's that materialises values: one trip, never counted in
    `_while_trips` (its name scope, `terrajax._materialize`)."""
    return "materialized" in str(eqn.source_info.name_stack)


def _while_trips(closed, *args) -> list[int]:
    """Iterations of each while loop, in the order they run, of one evaluation.

    Evaluates `closed` equation by equation, entering the calls of `CALLS` and
    running each `while` in Python (one state: cheap); other primitives, and
    loops inside them, run as bound.
    """
    import jax
    from jax.extend import core

    trips: list[int] = []

    def run(jaxpr, consts, args):
        env = dict(zip(jaxpr.constvars, consts)) | dict(zip(jaxpr.invars, args))
        read = lambda v: v.val if isinstance(v, core.Literal) else env[v]  # noqa: E731
        for eqn in jaxpr.eqns:
            vals = [read(v) for v in eqn.invars]
            inner = eqn.params.get("jaxpr", eqn.params.get("call_jaxpr"))
            if eqn.primitive.name in CALLS and inner is not None:
                closed = hasattr(inner, "consts")
                out = run(inner.jaxpr if closed else inner, inner.consts if closed else [], vals)
            elif eqn.primitive.name == "while" and not _one_trip(eqn):
                p = eqn.params
                nc, nb = p["cond_nconsts"], p["body_nconsts"]
                cond, body = p["cond_jaxpr"], p["body_jaxpr"]
                cc, bc, carry = vals[:nc], vals[nc : nc + nb], vals[nc + nb :]
                slot, k = len(trips), 0
                trips.append(0)
                while bool(jax.core.eval_jaxpr(cond.jaxpr, cond.consts, *cc, *carry)[0]):
                    carry = run(body.jaxpr, body.consts, [*bc, *carry])
                    k += 1
                trips[slot] = k
                out = carry
            else:
                out = eqn.primitive.bind(*vals, **eqn.params)
                out = out if eqn.primitive.multiple_results else [out]
            env.update(zip(eqn.outvars, out))
        return [read(v) for v in jaxpr.outvars]

    run(closed.jaxpr, closed.consts, args)
    return trips


def _is_fast_exp(jaxpr) -> bool:
    """terrajax's polynomial exp (its name scope): its multiplies, adds and bit
    operations count as one "fast_exp" per element, beside XLA's "exp"."""
    from terrajax.kernels import FAST_EXP_SCOPE

    return bool(jaxpr.eqns) and all(
        FAST_EXP_SCOPE in str(e.source_info.name_stack) for e in jaxpr.eqns
    )


def _census(jaxpr, trips, mult: float = 1.0, counts=None) -> Counter:
    """Elements produced per primitive (per state), loops unrolled by trip count.

    `trips`: an iterator over the while loops' iteration counts, in the order
    the census meets them (`_while_trips`' order for loops that are not nested).
    """
    from jax.extend.core import ClosedJaxpr, Jaxpr

    counts = Counter() if counts is None else counts
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        sub = []
        m = mult
        if name == "custom_jvp_call" and _is_fast_exp(eqn.params["call_jaxpr"].jaxpr):
            counts["fast_exp"] += m * sum(int(np.prod(o.aval.shape)) for o in eqn.outvars)
            continue
        if name == "scan":
            m = mult * eqn.params["length"]
            sub = [eqn.params["jaxpr"].jaxpr]
        elif name == "while":
            m = mult * (1 if _one_trip(eqn) else next(trips))
            sub = [eqn.params["body_jaxpr"].jaxpr, eqn.params["cond_jaxpr"].jaxpr]
        else:
            for v in eqn.params.values():
                for j in v if isinstance(v, (tuple, list)) else [v]:
                    if isinstance(j, ClosedJaxpr):
                        sub.append(j.jaxpr)
                    elif isinstance(j, Jaxpr):
                        sub.append(j)
        if sub:
            for s in sub:
                _census(s, trips, m, counts)
            continue
        size = sum(int(np.prod(o.aval.shape)) for o in eqn.outvars if hasattr(o.aval, "shape"))
        counts[name] += m * size
    return counts


#: The quadrature passes of `wheel_forces`, as `contact_integrals` options, with
#: their panels per state (the coarse F_z: one rear, one front; else 4 + 4).
PASSES = {
    "one coarse F_z": ({"normal_only": True, "coarse": True}, 2),
    "the fine F_z": ({"normal_only": True}, 8),
    "the four forces": ({}, 8),
}


def pass_census(nodes=(6, 8)) -> dict:
    """Elements per state of each quadrature pass, split into per node and per state.

    Each pass is counted at two node counts per panel of the default level (the
    rules are the same kind at both); the difference gives the elements of one
    quadrature node (per panel), the rest those computed once per state
    (angles, cuts, rules). One state, float64, driving at s = 0.3, beta = 0.2.

    Returns:
        {pass: {"per_node": Counter, "per_state": Counter, "total": Counter}}, the
        total at the larger node count.
    """
    import jax
    import jax.numpy as jnp

    import terrajax as tj

    soil, wheel = tj.soils.get("ishigami2006-regolith"), tj.Wheel(0.09, 0.11)
    low, high = nodes
    out = {}
    with jax.enable_x64(True):
        state = [jnp.asarray(v) for v in (0.01, 0.3, 0.2)]
        for name, (options, panels) in PASSES.items():
            counts = {}
            for k in nodes:
                jaxpr = jax.make_jaxpr(
                    lambda h, s, b, k=k: tj.kernels.contact_integrals(
                        soil, wheel, h, s, b, tj.EARTH, nodes=k, **options
                    )
                )(*state)
                counts[k] = _census(jaxpr.jaxpr, iter(()))
            keys = set(counts[low]) | set(counts[high])
            per_node = Counter(
                {p: (counts[high][p] - counts[low][p]) / ((high - low) * panels) for p in keys}
            )
            per_state = Counter({p: counts[high][p] - per_node[p] * high * panels for p in keys})
            out[name] = {"per_node": per_node, "per_state": per_state, "total": counts[high]}
    return out


def _phases(n: int, repeats: int, budget_s: float) -> dict:
    """ns/state of the kernel's pieces, float64, timed interleaved on n states.

    one F_z: `contact_integrals(normal_only=True)` at the default level (the
    fine phase of the sinkage solve evaluates one per step, usually one per
    solve); one coarse F_z: the same with `coarse=True` (its first phase,
    usually three); all forces: the
    full `contact_integrals` (the final evaluation); all forces + d/dh: the
    same under `jax.jvp` in h (what a gradient linearises at the root, not
    the forward pass); solve: `solve_sinkage`; total: `_wheel_forces`.
    """
    import jax
    import jax.numpy as jnp

    import terrajax as tj
    from terrajax import solve_sinkage
    from terrajax.kernels import contact_integrals
    from terrajax.kernels import wheel_forces as _wheel_forces

    from .bench_contact import states

    soil, wheel = tj.soils.get("ishigami2006-regolith"), tj.Wheel(0.09, 0.11)
    st = {k: jnp.asarray(v) for k, v in states(n).items()}
    h = jnp.full(n, 0.01)

    def fz(h, coarse=False):
        return contact_integrals(
            soil, wheel, h, st["slip"], st["slip_angle"], 9.80665, normal_only=True, coarse=coarse
        )["normal_force"]

    def forces(h):
        return contact_integrals(soil, wheel, h, st["slip"], st["slip_angle"], 9.80665)

    fns = {
        "one F_z (fine secant step)": tj.jit(fz),
        "one coarse F_z (coarse secant step)": tj.jit(lambda h: fz(h, coarse=True)),
        "all forces + d/dh (gradient's linearisation)": tj.jit(
            lambda h: jax.jvp(forces, (h,), (jnp.ones_like(h),))
        ),
        "sinkage solve": tj.jit(
            lambda h: solve_sinkage(soil, wheel, st["load"], st["slip"], st["slip_angle"])
        ),
        "all forces at h": tj.jit(forces),
        "wheel_forces (total)": tj.jit(
            lambda h: _wheel_forces(
                soil, wheel, st["load"], st["slip"], st["slip_angle"], 9.80665, tj.DEFAULT_NODES
            )
        ),
    }
    for f in fns.values():
        block(f(h))
    t = interleaved(
        {k: (lambda f=f: block(f(h))) for k, f in fns.items()}, repeats, budget_s=budget_s
    )
    return {
        k: dict(ns_per_state=v["median"] / n * 1e9, rel_iqr=v["rel_iqr"], n=v["n"])
        for k, v in t.items()
    }


def run(quick: bool = False, budget_s: float = 60.0) -> dict:
    """Micro-benchmark and op census; returns ns/op, ops/state, predicted ns/state."""
    import jax
    import jax.numpy as jnp

    import terrajax as tj
    from terrajax.kernels import wheel_forces as _wheel_forces

    n = 2**16 if quick else 2**20
    soil, wheel = tj.soils.get("ishigami2006-regolith"), tj.Wheel(0.09, 0.11)
    res = {
        "micro_elements": n,
        "ns_per_element": {},
        "ops_per_state": {},
        "predicted_ns_per_state": {},
    }
    with jax.enable_x64(True):
        for dt in ("float64", "float32"):
            res["ns_per_element"][dt] = _micro(dt, n, 3 if quick else 7)
            one = [jnp.asarray(v, dt) for v in (40.0, 0.3, 0.2)]
            out = tj.jit(_wheel_forces, static_argnames="nodes")(
                soil, wheel, *one, 9.80665, nodes=tj.DEFAULT_NODES
            )
            steps = float(out.num_steps)
            jaxpr = jax.make_jaxpr(
                lambda *a: _wheel_forces(soil, wheel, *a, 9.80665, tj.DEFAULT_NODES)
            )(*one)
            # The solve's loops: the coarse F_z's, then the fine quadrature's.
            coarse, fine = _while_trips(jaxpr, *one)
            counts = _census(jaxpr.jaxpr, iter([coarse, fine]))
            costly = {k: float(counts.get(k, 0)) for k in COSTLY if counts.get(k, 0)}
            cheap = float(sum(v for k, v in counts.items() if k not in COSTLY))
            ns = res["ns_per_element"][dt]
            pred = {k: v * ns[k] for k, v in costly.items()}
            transcendental = float(sum(pred.values()))
            # Cheap ops (add, mul, select, compare, broadcast...) at the fused
            # cost: a lower bound, XLA does not fuse everything.
            pred["other (fused mul_add cost)"] = cheap * ns["fused mul_add x32"]
            res["ops_per_state"][dt] = dict(
                costly, other=cheap, coarse_steps=float(coarse), fine_steps=steps
            )
            res["predicted_ns_per_state"][dt] = dict(
                pred, transcendental=transcendental, total=float(sum(pred.values()))
            )
    with jax.enable_x64(True):
        res["phases_float64"] = _phases(256 if quick else 4096, 3 if quick else 7, budget_s)
    rows = []
    for k in list(COSTLY) + ["mul_add (reference)", "fused mul_add x32"]:
        c64 = (
            res["ops_per_state"]["float64"].get(k, 0.0)
            if k in COSTLY
            else (res["ops_per_state"]["float64"]["other"] if k.startswith("fused") else 0.0)
        )
        rows.append(
            [
                k,
                f"{res['ns_per_element']['float64'][k]:.3g}",
                f"{res['ns_per_element']['float32'][k]:.3g}",
                f"{c64:.0f}",
                f"{c64 * res['ns_per_element']['float64'][k] / 1e3:.1f}",
            ]
        )
    print_table(
        f"where the time goes ({jax.devices()[0].device_kind}): ns/element of XLA ops "
        f"({n} elements, medians) x elements per state of _wheel_forces "
        f"(F_z evaluations: {res['ops_per_state']['float64']['coarse_steps']:.0f} coarse, "
        f"{res['ops_per_state']['float64']['fine_steps']:.0f} fine)",
        ["op", "ns f64", "ns f32", "elements/state f64", "us/state f64"],
        rows,
    )
    print_table(
        "phases of the float64 kernel (interleaved medians)",
        ["phase", "us/state", "spread", "reps"],
        [
            [k, f"{v['ns_per_state'] / 1e3:.1f}", f"{v['rel_iqr'] * 100:.0f}%", v["n"]]
            for k, v in res["phases_float64"].items()
        ],
    )
    passes = pass_census()
    res["pass_census"] = {
        k: {part: dict(v[part]) for part in ("per_node", "per_state", "total")}
        for k, v in passes.items()
    }
    print_table(
        "elements per state of each quadrature pass (float64, default level's rules; "
        "a node is one point of one panel)",
        ["pass", "panels", "per node", "selects/node", "per state", "total at 8 nodes"],
        [
            [
                k,
                PASSES[k][1],
                f"{sum(v['per_node'].values()):.0f}",
                f"{v['per_node'].get('select_n', 0):.0f}",
                f"{sum(v['per_state'].values()):.0f}",
                f"{sum(v['total'].values()):.0f}",
            ]
            for k, v in passes.items()
        ],
    )
    for dt in ("float64", "float32"):
        p = res["predicted_ns_per_state"][dt]
        print(
            f"  {dt}: transcendentals alone {p['transcendental'] / 1e3:.1f} us/state "
            f"(<= {1e9 / p['transcendental']:.3g} states/s); with the other ops at fused "
            f"cost {p['total'] / 1e3:.1f} us/state (<= {1e9 / p['total']:.3g} states/s)"
        )
    return res
