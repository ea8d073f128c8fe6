"""Quadrature rules of the contact panels on [0, 1] (NumPy, at trace time).

Gauss-Legendre nodes after a change of variables S(u) per panel: plain
inside the panels, one-sided integer powers at the two singular ends of the
patch (theta_r, theta_f), the cubic smoothstep inside the panels of a
skid-reversal state; `terrajax._contact` explains why and gives the
measured errors.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "gauss_legendre",
    "panel_rules",
    "crowded_rear_rule",
    "steep_front_rule",
    "CROWDED_RATIO",
    "VERY_CROWDED_RATIO",
    "VERY_CROWDED_RATIO_BLUNT",
    "SHARP_N",
    "STEEP_FRONT_RATIO",
]


def gauss_legendre(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] (float64 NumPy)."""
    u, w = np.polynomial.legendre.leggauss(nodes)
    return 0.5 * (u + 1.0), 0.5 * w


def panel_rules(nodes: int, reversal: bool) -> tuple[np.ndarray, ...]:
    """Nodes S(u_i) and weights w_i S'(u_i) per panel on [0, 1] (float64 NumPy).

    Returns (rear nodes, rear weights, front nodes, front weights), of shapes
    (4, nodes) each. Rear panel 0 starts at theta_r (u = 0), front
    panel 3 ends at theta_f (u = 1): those two ends are singular (module
    docstring; `terrajax._contact`). `reversal`: the rule of states with a skid
    reversal.
    """
    u, w = gauss_legendre(nodes)
    if reversal:
        inner = (u * u * (3.0 - 2.0 * u), w * 6.0 * u * (1.0 - u))  # cubic smoothstep
        rear_power, front_power = 2, 2
    else:
        inner = (u, w)
        # u^3 at theta_r; at theta_f, where the shear layer lies, 1 - (1 - u)^2
        # keeps more nodes inside the layer (measured best of powers 2-4).
        rear_power, front_power = 3, 2
    a, v = rear_power, 1.0 - u
    at_rear = (u**a, w * a * u ** (a - 1))
    a = front_power
    at_front = (1.0 - v**a, w * a * v ** (a - 1))
    rear = [at_rear, inner, inner, inner]
    front = [inner, inner, inner, at_front]
    return tuple(np.stack([rule[i] for rule in side]) for side in (rear, front) for i in (0, 1))


#: An inner rear panel wider than this many times its distance to theta_r is
#: graded towards its start, S(u) = u^2 (`crowded_rear_rule`) ...
CROWDED_RATIO = 8.0
#: ... and beyond this many times, S(u) = u^3, where the stress law's exponent
#: is below `SHARP_N` ...
VERY_CROWDED_RATIO = 75.0
#: ... or beyond this many times where it is not
#: (`terrajax._breakpoints.very_crowded_ratio`).
VERY_CROWDED_RATIO_BLUNT = 300.0
#: The exponent n below which the branch point at theta_r counts as sharp.
SHARP_N = 0.6


def crowded_rear_rule(nodes: int, power: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The rear rule of a panel that starts next to theta_r (float64 NumPy).

    Returns (nodes, weights) of shape (4, nodes): rear panel 0 as in
    `panel_rules`, the inner panels graded towards their start, S(u) =
    u^power. An inner panel much wider than its distance d to theta_r has the
    stress law's branch point at a relative distance d / width before its
    start; u^p moves it to (d / width)^(1/p)
    (`terrajax._breakpoints.split_rear_panel`). The kernel takes p = 2 beyond
    `CROWDED_RATIO`, p = 3 beyond `VERY_CROWDED_RATIO` (`VERY_CROWDED_RATIO_BLUNT`
    where n >= `SHARP_N`; since session 22, 30 for every n before). Measured on slips
    that put a j_x root within 1e-4 of the rear region above theta_r (2850
    states per seed, the n = 0.5 clayey soil's the hardest): p = 2 from 4x
    (session 20) left up to 9.6e-7 of the load, u^2 is worse than Gauss-Legendre
    itself below ~8x (a panel that ends at a j_x root: 2e-6 against 1e-8), and
    the ratios 6 or 12 in place of 8 left 3 and 6 states beyond 1e-7 of 8550.
    """
    u, w = gauss_legendre(nodes)
    rear_u, rear_w = panel_rules(nodes, False)[:2]
    graded = (u**power, power * w * u ** (power - 1))
    return tuple(np.stack([r[0]] + [g] * (len(r) - 1)) for r, g in zip((rear_u, rear_w), graded))


#: A state whose front geometric cuts are more than this many times apart takes
#: `steep_front_rule` (`terrajax._contact` says why 7).
STEEP_FRONT_RATIO = 7.0


def steep_front_rule(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """The front rule of a state whose front cuts are far apart (float64 NumPy).

    Returns (nodes, weights) of shape (4, nodes): the inner front panels
    graded towards theta_f (u = 1), S(u) = 1 - (1 - u)^2, front panel 3 as in
    `panel_rules`. Where the geometric cuts are more than 7 times apart, each
    inner panel is over 6 times wider than its distance to theta_f, where the
    stress is singular (`terrajax._contact`).
    """
    u, w = gauss_legendre(nodes)
    v = 1.0 - u
    front_u, front_w = panel_rules(nodes, False)[2:]
    graded = (1.0 - v * v, 2.0 * w * v)
    return tuple(
        np.concatenate([np.stack([g] * (len(f) - 1)), f[-1:]])
        for f, g in zip((front_u, front_w), graded)
    )
