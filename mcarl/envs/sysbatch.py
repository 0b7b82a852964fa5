"""Per-env Systems stored cheaply: only the leaves that differ between envs AND matter.

A brax ``System`` (an ``mjx.Model``) has a few hundred array leaves. Per-episode morphology and
env-factor randomisation changes a few of them (masses, inertias, body/geom positions, joint
ranges, actuator gains, floor friction, ...). The env keeps only those leaves in its state (one
copy per env) and rebuilds a full System on every step by putting them into the shared base
System's leaf list; inside ``vmap`` the stored leaves are batched and every other leaf stays a
single unbatched constant, so mjx.step sees exactly the same computation as for one System.

Which leaves to store is decided once, exactly, from jaxprs:

* ``output_dependence(fn, *args)``: which output leaves of ``fn`` depend on its inputs (the
  leaves the morphology edit actually computes from the vectors; the rest are copies of the base);
* ``input_dependence(fn, args, argnum)``: which leaves of argument ``argnum`` the outputs of
  ``fn`` depend on (the model leaves ``mjx.step`` reads).

Both walk the jaxpr's equations (any dependent input of an equation makes all its outputs
dependent; nested jaxprs are treated as one equation, which is conservative).
"""
from __future__ import annotations

from typing import Dict, List, Sequence

import jax
from jax.extend import core as jcore


def _is_var(v) -> bool:
    return not isinstance(v, jcore.Literal)


def output_dependence(fn, *args) -> List[bool]:
    """For every flattened output leaf of ``fn(*args)``: does it depend on any input?"""
    closed = jax.make_jaxpr(fn)(*args)
    jaxpr = closed.jaxpr
    dep = set(jaxpr.invars)
    for eqn in jaxpr.eqns:
        if any(_is_var(v) and v in dep for v in eqn.invars):
            dep.update(eqn.outvars)
    return [_is_var(v) and v in dep for v in jaxpr.outvars]


def input_dependence(fn, args: Sequence, argnum: int) -> List[bool]:
    """For every flattened leaf of ``args[argnum]``: does any output of ``fn(*args)`` depend on it?"""
    closed = jax.make_jaxpr(fn)(*args)
    jaxpr = closed.jaxpr
    n_before = sum(len(jax.tree_util.tree_leaves(a)) for a in args[:argnum])
    n_this = len(jax.tree_util.tree_leaves(args[argnum]))
    needed = {v for v in jaxpr.outvars if _is_var(v)}
    for eqn in reversed(jaxpr.eqns):
        if any(v in needed for v in eqn.outvars):
            needed.update(v for v in eqn.invars if _is_var(v))
    invars = jaxpr.invars[n_before:n_before + n_this]
    return [v in needed for v in invars]


def leaf_names(tree) -> List[str]:
    """'a.b.c'-style names of the flattened leaves of ``tree`` (attribute / dict keys)."""
    out = []
    for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0]:
        parts = []
        for k in path:
            if isinstance(k, jax.tree_util.GetAttrKey):
                parts.append(k.name)
            elif isinstance(k, jax.tree_util.DictKey):
                parts.append(str(k.key))
            else:
                parts.append(str(getattr(k, "idx", k)))
        out.append(".".join(parts))
    return out


class SysBatch:
    """Split of a base System into shared leaves and the named leaves stored per env.

    ``fields(sys)`` -> {name: leaf} of the per-env leaves of a full System (e.g. an edited one);
    ``build(fields)`` -> a full System whose per-env leaves come from ``fields``.
    Not a pytree itself: it holds the base System as a constant of the env.
    """

    def __init__(self, base, names: Sequence[str]):
        self._leaves, self._treedef = jax.tree_util.tree_flatten(base)
        all_names = leaf_names(base)
        index = {n: i for i, n in enumerate(all_names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise ValueError(f"System has no leaves named {missing}")
        self.names = tuple(sorted(set(names), key=index.__getitem__))
        self._index = tuple(index[n] for n in self.names)
        self.base = base

    def fields(self, sys) -> Dict[str, jax.Array]:
        leaves = jax.tree_util.tree_leaves(sys)
        return {n: leaves[i] for n, i in zip(self.names, self._index)}

    def base_fields(self) -> Dict[str, jax.Array]:
        return {n: self._leaves[i] for n, i in zip(self.names, self._index)}

    def build(self, fields: Dict[str, jax.Array]):
        leaves = list(self._leaves)
        for n, i in zip(self.names, self._index):
            leaves[i] = fields[n]
        return jax.tree_util.tree_unflatten(self._treedef, leaves)
