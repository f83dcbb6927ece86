"""Sums whose float rounding does not depend on how XLA compiles them: the same bits for a scene scored
alone or in a batch of any size.

``jnp.sum`` lowers to one XLA ``reduce``, and XLA picks the order of its additions per program: on CPU a
reduction over the minor axis is vectorised with several partial sums, and how it splits them depends on the
shapes around it, so the same scene vmapped in a batch of 4 or more gets other float32 roundings than alone
(one ulp, which the report's 6 significant digits show now and then). ``ordered_sum`` fixes the order itself:
it pads the summed axes (flattened, row-major) with zeros to a power of two and adds the two halves, then
the halves of that, down to one element. Each step is an elementwise IEEE addition, which rounds the same
whatever the vectorisation, so the result depends only on the values and their order along the summed axes.
It does the n - 1 additions a reduction does and differentiates like any sum, but XLA fuses it less well:
scoring a chunk of 32 dev rooms took about 1.1-2.5 ms a room more than with ``jnp.sum`` (README,
Benchmarks).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

Array = jax.Array


def ordered_sum(x: Array, axis: int | tuple[int, ...] = -1) -> Array:
    """``jnp.sum(x, axis)`` by pairwise halving in a fixed order (bits independent of batching)."""
    axes = (axis,) if isinstance(axis, int) else tuple(axis)
    axes = tuple(sorted(a % x.ndim for a in axes))
    keep = [a for a in range(x.ndim) if a not in axes]
    x = jnp.transpose(x, keep + list(axes))
    lead = x.shape[:len(keep)]
    n = math.prod(x.shape[len(keep):])
    x = x.reshape(lead + (n,))
    size = 1 << max(0, n - 1).bit_length()
    if size != n:
        x = jnp.concatenate([x, jnp.zeros(lead + (size - n,), x.dtype)], axis=-1)
    while size > 1:
        size //= 2
        x = x[..., :size] + x[..., size:]
    return x[..., 0]


def ordered_mean(x: Array, axis: int | tuple[int, ...] = -1) -> Array:
    """``jnp.mean`` as ``ordered_sum / n``."""
    axes = (axis,) if isinstance(axis, int) else tuple(axis)
    return ordered_sum(x, axes) / math.prod(x.shape[a] for a in axes)
