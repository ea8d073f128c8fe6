"""Each state's quadrature rules, chosen among the constants of `terrajax._rules`.

Every rule is a whole (4, nodes) constant and a state takes one by `where`:
cheaper than any rule built per state (a test per node on the front rows
made `tj.wheel_forces` 1.7x slower under `tj.jit`, per-state sinh nodes
1.14x, session 22; rows built per state 3.2x and one index into a table of
rules 2.2x, session 23).
"""

from __future__ import annotations

import jax.numpy as jnp

from ._rules import (
    crowded_rear_rule,
    graded_front_rules,
    panel_rules,
    reversal_graded_rules,
    reversal_layer_rules,
)

__all__ = ["chosen_rules"]


def chosen_rules(nodes, dtype, reversal, ratio, stretch, lend, level):
    """The rules of each state's rear and front panels.

    Args:
        nodes: Gauss-Legendre nodes per panel.
        dtype: the states' floating dtype.
        reversal: states whose theta_t is a cut (a skid reversal).
        ratio: the front cuts' geometric ratio (-).
        stretch: a reversal's front panel 1 width over its distance to
            theta_f where it ends at theta_t, else 0 (-).
        lend: near-locked reversal states (`terrajax._reversal`).
        level: their front rule (`reversal_layer_rules`' `front[level]`).

    Returns (u_r, w_r, u_f, w_f, crowded): nodes S(u) and weights of the rear
    and front panels, each (..., 4, nodes), and the crowded rear rules
    (`crowded_rear_rule`, powers 2 and 3) as (nodes, weights) pairs.
    """

    def col(x):  # a per-state value against the (panel, node) axes
        return jnp.asarray(x)[..., None, None]

    def choose(where, rule, other):
        return jnp.where(col(where), jnp.asarray(rule, dtype), jnp.asarray(other, dtype))

    # The reversal rule where theta_t is a cut, else the paper rule.
    reversal_rule = panel_rules(nodes, True)
    u_r, w_r, u_f, w_f = (
        choose(reversal, b, a) for a, b in zip(panel_rules(nodes, False), reversal_rule)
    )
    # Where the front's geometric ratio exceeds 3, each inner front panel is
    # over 2x wider than its distance to theta_f (a thin shear layer, or a
    # j_x root next to theta_f): a sinh-graded rule (`graded_front_rules`).
    # Plain Gauss-Legendre left 1-2e-7 of the load at ratios of 5-7.5, and the
    # power 1 - (1 - u)^2 of sessions 20-21 above 7 up to 2e-7.
    for start, graded_u, graded_w in graded_front_rules(nodes):
        graded = (ratio > start) & ~reversal
        u_f, w_f = choose(graded, graded_u, u_f), choose(graded, graded_w, w_f)
    # A reversal's panel that ends at theta_t, graded by its stretch.
    for start, graded_u, graded_w in reversal_graded_rules(nodes):
        graded = stretch + 1.0 > start
        u_f, w_f = choose(graded, graded_u, u_f), choose(graded, graded_w, w_f)
    # A near-locked reversal's own rules, the front's by level.
    lent = reversal_layer_rules(nodes)
    u_r, w_r = choose(lend, lent["rear"][0], u_r), choose(lend, lent["rear"][1], w_r)
    for k, (lent_u, lent_w) in enumerate(lent["front"]):
        chosen = lend & (level == k)
        u_f, w_f = choose(chosen, lent_u, u_f), choose(chosen, lent_w, w_f)
    # The reversal rule (the smoothstep) already clusters nodes at both ends.
    # Rear panel 0 always takes its crowded rule (it starts at theta_r), the
    # same as `u_r`'s; a lent state's other panels are never crowded.
    crowded = []
    for power in (2, 3):
        rule = zip(crowded_rear_rule(nodes, power), reversal_rule)
        crowded.append(tuple(choose(reversal, b, a) for a, b in rule))
    return u_r, w_r, u_f, w_f, crowded
