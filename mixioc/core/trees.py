"""Stacking pytrees of Equinox modules on a leading axis, and taking one back out.

A stack of fits (one vmapped program) returns its models stacked; these two functions are the
only way the package goes between one model and many.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp


def stack(trees: list):
    """Stack the array leaves of trees of one structure on a new leading axis; the
    non-array parts (static fields, functions) are taken from the first tree."""
    if not trees:
        raise ValueError("nothing to stack")
    arrays = [eqx.filter(tree, eqx.is_array) for tree in trees]
    rest = eqx.filter(trees[0], eqx.is_array, inverse=True)
    stacked = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *arrays)
    return eqx.combine(stacked, rest)


def take(tree, index: int):
    """Entry `index` of a stacked tree: every array leaf indexed on its leading axis."""
    return jax.tree_util.tree_map(lambda a: a[index] if eqx.is_array(a) else a, tree)


def stacked_by_size(sizes: list[int], fit_group) -> object:
    """Results stacked in the order of `sizes`, made by `fit_group(members)` once per group
    of equal size (a list of positions; it returns their results stacked in that order), so
    that each group is one vmapped program."""
    groups: dict[int, list[int]] = {}
    for position, size in enumerate(sizes):
        groups.setdefault(size, []).append(position)
    if len(groups) == 1:
        return fit_group(next(iter(groups.values())))
    made = {}
    for members in groups.values():
        stacked = fit_group(members)
        made.update({position: take(stacked, j) for j, position in enumerate(members)})
    return stack([made[position] for position in range(len(sizes))])
