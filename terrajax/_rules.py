"""Quadrature rules of the contact panels on [0, 1] (NumPy, at trace time).

Gauss-Legendre nodes after a change of variables S(u) per panel: plain
inside the panels, one-sided integer powers at the two singular ends of the
patch (theta_r, theta_f), the cubic smoothstep inside the panels of a
skid-reversal state, powers towards theta_r for crowded inner rear panels
and sinh maps towards theta_f for steeply graded fronts; `terrajax._contact`
and docs/model.md explain why and give the measured errors.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "gauss_legendre",
    "panel_rules",
    "crowded_rear_rule",
    "graded_front_rules",
    "CROWDED_RATIO",
    "VERY_CROWDED_RATIO",
    "VERY_CROWDED_RATIO_BLUNT",
    "SHARP_N",
    "GRADED_FRONT_RATIO",
    "FRONT_GRADING",
    "FRONT_LADDER",
    "MAX_FRONT_RATIO",
    "reversal_graded_rules",
    "REVERSAL_GRADED_NODES",
    "REVERSAL_MAX_STRETCH",
    "reversal_layer_rules",
    "REVERSAL_LAYER_WIDTHS",
    "REVERSAL_FRONT_LAYER_WIDTHS",
    "REVERSAL_Y_LAYER_WIDTHS",
    "REVERSAL_LAYER_MU",
    "REVERSAL_MU_LADDER",
    "REVERSAL_FRONT_MU",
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


#: A state whose front geometric cuts are more than this many times apart
#: grades its inner front panels towards theta_f (`graded_front_rules`) ...
GRADED_FRONT_RATIO = 3.0
#: ... with a sinh map of strength mu = 0.75 asinh(ratio - 1) ...
FRONT_GRADING = 0.75
#: ... rounded to a ladder of this factor.
FRONT_LADDER = 1.3
#: The front's largest geometric ratio: a j_x root that replaces the layer's
#: cut is floored at 1e-6 of the region (`terrajax._contact`).
MAX_FRONT_RATIO = 100.0


def graded_front_rules(
    nodes: int, max_ratio: float = MAX_FRONT_RATIO
) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """The front rules of states whose front cuts are far apart (float64 NumPy).

    An inner front panel R times wider than its distance e to theta_f, where
    the stress is singular (`terrajax._contact`: R = ratio - 1 for the
    front's geometric ratio), gets the sinh map (Johnston & Elliott 2005)
    theta_f - theta = e (1 + sinh(mu (1 - u))), mu = asinh(R) at full
    strength: it moves the singularity from 1/R of the width beyond the
    panel's end to asinh(1)/mu in u, about 0.4 against 0.22 at R = 4.6, so
    that 8 nodes reach ~5e-9 of the load where plain Gauss-Legendre left
    1-2e-7 (a j_x root at theta_f, docs/model.md). 0.75 of that strength
    keeps the panel's far end fine enough (0.6 and 0.9 were worse). mu is
    rounded to a ladder of factor `FRONT_LADDER` (1.5 was worse), so the
    rules are constants selected per state.

    `max_ratio`: the ratio where the ladder ends (its last rule serves every
    state beyond).

    Returns a list of (ratio, nodes, weights), ascending in ratio: a state
    whose geometric ratio exceeds `ratio` takes that rule (the last such);
    nodes and weights have shape (4, nodes), the inner front panels graded
    and front panel 3 as in `panel_rules`.

    References:
        P. R. Johnston, D. Elliott, "A sinh transformation for evaluating
        nearly singular boundary element integrals", Int. J. Numer. Methods
        Eng. 62(4), 564-578, 2005.
    """
    u, w = gauss_legendre(nodes)
    v = 1.0 - u
    front_u, front_w = panel_rules(nodes, False)[2:]
    first = FRONT_GRADING * np.arcsinh(GRADED_FRONT_RATIO - 1.0)
    rules, level = [], 0
    while True:
        mu = first * FRONT_LADDER**level
        # The ratio where rounding log(mu) to the ladder moves to this level.
        start = 1.0 + np.sinh(mu / np.sqrt(FRONT_LADDER) / FRONT_GRADING)
        if level == 0:
            start = GRADED_FRONT_RATIO
        if start >= max_ratio:
            return rules
        graded = (1.0 - np.sinh(mu * v) / np.sinh(mu), w * mu * np.cosh(mu * v) / np.sinh(mu))
        node_u, node_w = (
            np.concatenate([np.stack([g] * (len(f) - 1)), f[-1:]])
            for f, g in zip((front_u, front_w), graded)
        )
        rules.append((float(start), node_u, node_w))
        level += 1


#: Above this many nodes a skid reversal's front panel that ends at theta_t,
#: c_t short of theta_f where the stress is singular, is graded as
#: `graded_front_rules` grades a plain front, by its width over c_t (its
#: stretch), up to a stretch of `REVERSAL_MAX_STRETCH` (beyond, the reversal
#: rule again). Session 24, 1600 random braking states with a reversal (s in
#: [-0.9, 0], [-1, 1], [-0.5, 0], [-0.01, 0]): at 24 nodes 78 beyond 1e-10 of
#: the load before, 1 after. At 8 nodes the same (capped at 1e3) took 67
#: beyond 1e-7 to 40 but made `tj.wheel_forces` 4-10 % slower on every state
#: (its ladder's selections), so the default level keeps the reversal rule.
REVERSAL_GRADED_NODES = 12
REVERSAL_MAX_STRETCH = 1e6


def reversal_graded_rules(nodes: int) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """The front rules of skid-reversal states whose panel 1 ends at theta_t
    and is stretched (float64 NumPy; none at `REVERSAL_GRADED_NODES` nodes or
    fewer).

    As `graded_front_rules` (the same ladder, in stretch + 1), but only front
    panel 1 graded towards theta_t; panels 0, 2 and 3 keep the reversal rule
    of `panel_rules` (panel 2 starts at theta_t, where the front zone's
    shear layer lies, and grading panel 0 as well lost accuracy on other
    states). Returns a list of (stretch + 1, nodes, weights), ascending; its
    last entry, at `REVERSAL_MAX_STRETCH`, is the reversal rule itself:
    there theta_t is all but theta_f, and the reversal rule's clustering at
    the panel's end, which a capped sinh map lacks, suits the singularity.
    """
    if nodes <= REVERSAL_GRADED_NODES:
        return []
    reversal_u, reversal_w = panel_rules(nodes, True)[2:]
    rules = []
    for start, graded_u, graded_w in graded_front_rules(nodes, REVERSAL_MAX_STRETCH):
        node_u, node_w = reversal_u.copy(), reversal_w.copy()
        node_u[1], node_w[1] = graded_u[1], graded_w[1]
        rules.append((start, node_u, node_w))
    return rules + [(REVERSAL_MAX_STRETCH + 1.0, reversal_u, reversal_w)]


#: A near-locked skid reversal's layer panels span this many e-folding widths
#: of the shear factor at theta_t (both sides) ...
REVERSAL_LAYER_WIDTHS = 20.0
#: ... this many of the front zone's at theta_f ...
REVERSAL_FRONT_LAYER_WIDTHS = 50.0
#: ... and this many of j_y's at theta_f, inside the last (`terrajax._reversal`).
REVERSAL_Y_LAYER_WIDTHS = 6.0
#: The sinh strength of the layer panels: mu = 0.6 asinh(20).
REVERSAL_LAYER_MU = 0.6 * float(np.arcsinh(REVERSAL_LAYER_WIDTHS))
#: The sinh strengths of the front zone's inner panel, graded towards theta_f:
#: two of a ladder of factor 1.5 (`reversal_layer_rules`; five from 1.5 were
#: no better on 600 states, one alone worse) ...
REVERSAL_MU_LADDER = (3.375, 5.0625)
#: ... and of its layer panel at theta_f.
REVERSAL_FRONT_MU = 3.375


def _sinh_towards_end(u, w, mu):
    """S(u) = 1 - sinh(mu (1 - u)) / sinh(mu): nodes graded towards u = 1."""
    return 1.0 - np.sinh(mu * (1.0 - u)) / np.sinh(mu), w * mu * np.cosh(mu * (1.0 - u)) / np.sinh(
        mu
    )


def reversal_layer_rules(nodes: int) -> dict[str, np.ndarray]:
    """The rules of a near-locked skid reversal's panels (float64 NumPy).

    The rear row covers [theta_r, theta_t] (`terrajax._reversal`): panel 0
    u^2 at theta_r (as the reversal rule's), panel 1 plain, panels 2 and 3
    graded towards theta_t, where the layer below theta_t lies (in panel 3,
    and past theta_m in panel 2 where it reaches that far; graded, panel 2
    costs nothing where it does not). The front row
    covers the front zone [theta_t, theta_f]: panel 0 the layer above
    theta_t, graded towards it; panel 1 graded towards theta_f by a sinh map
    of strength `REVERSAL_MU_LADDER[k]` (`front[k + 1]`; `front[0]`: plain
    Gauss-Legendre); panel 2, the front zone's layer at theta_f, by
    `REVERSAL_FRONT_MU`; panel 3 1 - (1 - u)^2 at theta_f. A layer of width d
    at a panel end in a panel 20 d wide takes 8 nodes to ~3e-7 of its own
    integral under sinh strength 0.6 asinh(20) (plain Gauss-Legendre: 3e-5);
    the strengths towards theta_f trade the stress law's branch point there
    against the panel's far end (docs/model.md, "Skid reversal near a locked
    wheel"). Whole (4, nodes) constants, chosen per state (as
    `graded_front_rules`): rows built per state made `wheel_forces` 3x
    slower, and one index into a table of rules 2.2x.

    Returns a dict: `rear` ((2, 4, nodes): nodes, weights) and `front` ((1 +
    len(REVERSAL_MU_LADDER), 2, 4, nodes)).
    """
    u, w = gauss_legendre(nodes)
    plain = np.stack([u, w])
    layer_end = np.stack(_sinh_towards_end(u, w, REVERSAL_LAYER_MU))
    layer_start = np.stack([1.0 - layer_end[0][::-1], layer_end[1][::-1]])
    paper, reversal = panel_rules(nodes, False), panel_rules(nodes, True)
    at_rear = np.stack([reversal[0][0], reversal[1][0]])
    at_front = np.stack([paper[2][3], paper[3][3]])
    at_front_layer = np.stack(_sinh_towards_end(u, w, REVERSAL_FRONT_MU))

    def side(*rows):
        return np.stack(rows, axis=1)

    inner = [plain] + [np.stack(_sinh_towards_end(u, w, mu)) for mu in REVERSAL_MU_LADDER]
    return {
        "rear": side(at_rear, plain, layer_end, layer_end),
        "front": np.stack([side(layer_start, rule, at_front_layer, at_front) for rule in inner]),
    }
