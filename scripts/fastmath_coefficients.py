"""Derive the minimax coefficients of `terrajax/_fastmath.py` (a record, not a build step).

Each polynomial p(t) in t = x^2 minimises the largest absolute error of
f(t) on [0, t_max] (Lawson's algorithm: weighted least squares with the
weights multiplied by the error after each pass, which converges to the
equioscillating minimax fit), in 40-digit arithmetic, then rounded to
doubles:

* sin(x)/x and cos(x) on |x| <= pi/2 (the half angles of the contact patch);
* 2 atanh(z)/z on |z| <= (sqrt2 - 1)/(sqrt2 + 1) (the log's mantissa);
* the sine and cosine in use (both levels) with their constant term fixed
  at 1 (`lawson_unit_constant`); the float32 ones without.

Needs mpmath (`python3 -m pip install mpmath`); prints each polynomial's
coefficients and its largest error on 4001 points. Run:
``python3 scripts/fastmath_coefficients.py`` (about 40 s).
"""

from __future__ import annotations

import mpmath as mp

mp.mp.dps = 40


def lawson(f, t_max, terms: int, points: int = 400, passes: int = 80):
    """Minimax coefficients (constant first) of a `terms`-term polynomial for f on [0, t_max]."""
    ts = [t_max * (1 - mp.cos(mp.pi * k / (points - 1))) / 2 for k in range(points)]
    ys = [f(t) for t in ts]
    weights = [mp.mpf(1)] * points
    for _ in range(passes):
        normal, rhs = mp.matrix(terms, terms), mp.matrix(terms, 1)
        for t, y, w in zip(ts, ys, weights):
            powers = [t**j for j in range(terms)]
            for i in range(terms):
                rhs[i] += w * powers[i] * y
                for j in range(terms):
                    normal[i, j] += w * powers[i] * powers[j]
        coeffs = mp.lu_solve(normal, rhs)
        errors = [abs(mp.polyval(coeffs[::-1], t) - y) for t, y in zip(ts, ys)]
        total = sum(w * e for w, e in zip(weights, errors))
        weights = [w * e / total for w, e in zip(weights, errors)]
    return [coeffs[j] for j in range(terms)]


def lawson_unit_constant(f, t_max, terms: int, points: int = 400, passes: int = 80):
    """As `lawson`, with the constant term fixed at f(0) = 1: p(t) = 1 + t q(t) minimises
    the largest |p - f|, so the error vanishes like t at t = 0 (the default level's sine
    and cosine: `terrajax/_fastmath.py` says why)."""
    ts = [t_max * (1 - mp.cos(mp.pi * k / (points - 1))) / 2 for k in range(1, points)]
    ys = [(f(t) - 1) / t for t in ts]
    weights = [mp.mpf(1)] * len(ts)
    for _ in range(passes):
        normal, rhs = mp.matrix(terms - 1, terms - 1), mp.matrix(terms - 1, 1)
        for t, y, w in zip(ts, ys, weights):
            powers = [t**j for j in range(terms - 1)]
            for i in range(terms - 1):
                rhs[i] += w * t * t * powers[i] * y
                for j in range(terms - 1):
                    normal[i, j] += w * t * t * powers[i] * powers[j]
        q = mp.lu_solve(normal, rhs)
        errors = [t * abs(mp.polyval(q[::-1], t) - y) for t, y in zip(ts, ys)]
        total = sum(w * e for w, e in zip(weights, errors))
        weights = [w * e / total for w, e in zip(weights, errors)]
    return [mp.mpf(1)] + [q[j] for j in range(terms - 1)]


def main() -> None:
    half_pi, z_max = mp.pi / 2, (mp.sqrt(2) - 1) / (mp.sqrt(2) + 1)
    functions = {
        "sin(x)/x": (lambda t: mp.sin(mp.sqrt(t)) / mp.sqrt(t) if t else mp.mpf(1), half_pi**2),
        "cos(x)": (lambda t: mp.cos(mp.sqrt(t)), half_pi**2),
        "2 atanh(z)/z": (
            lambda t: 2 * mp.atanh(mp.sqrt(t)) / mp.sqrt(t) if t else mp.mpf(2),
            z_max**2,
        ),
    }
    for name, terms_list in (("sin(x)/x", (7, 5)), ("cos(x)", (7, 6)), ("2 atanh(z)/z", (6, 4))):
        f, t_max = functions[name]
        for terms in terms_list:
            coeffs = [float(c) for c in lawson(f, t_max, terms)]
            grid = [t_max * k / 4000 for k in range(4001)]
            err = max(abs(mp.polyval([mp.mpf(c) for c in coeffs[::-1]], t) - f(t)) for t in grid)
            print(f"{name}, {terms} terms, max error {mp.nstr(err, 3)}:")
            print("    (" + ", ".join(repr(c) for c in coeffs) + ")")
    # The sine and cosine in use: constant term 1, 7 terms (reference grade) and 6 (default).
    for name, terms in (("sin(x)/x", 7), ("sin(x)/x", 6), ("cos(x)", 7), ("cos(x)", 6)):
        f, t_max = functions[name]
        coeffs = [float(c) for c in lawson_unit_constant(f, t_max, terms)]
        grid = [t_max * k / 4000 for k in range(4001)]
        err = max(abs(mp.polyval([mp.mpf(c) for c in coeffs[::-1]], t) - f(t)) for t in grid)
        print(f"{name}, {terms} terms, constant term 1, max error {mp.nstr(err, 3)}:")
        print("    (" + ", ".join(repr(c) for c in coeffs) + ")")


if __name__ == "__main__":
    main()
