"""Row compaction: the True entries of each row of a mask moved to the front (every search ends with it)."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def _compact(mask, cand, capacity, pad):
    """Move the True entries of each row of ``mask`` to the front: ``(idx [M, capacity], count [M])``.

    Why not cumsum + scatter (what jax-md does): on CPU the [M, C] scatter costs ~10 ns per
    element and dominated the rebuild (34 ms of 40 at 24k particles). Instead each row's mask
    is packed into 32-bit words, and slot k takes the position of the (k+1)-th set bit, found
    by a popcount binary search — elementwise work on [M, capacity] plus one gather (1.9 ms).
    Rows with more than ``capacity`` entries keep the first ``capacity``; count tells.
    """
    m, c = mask.shape
    nw = -(-c // 32)
    bits = jnp.pad(mask, ((0, 0), (0, nw * 32 - c))).reshape(m, nw, 32).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=2, dtype=jnp.uint32)  # [M, nw]
    counts = jax.lax.population_count(words).astype(jnp.int32)
    k = jnp.arange(capacity, dtype=jnp.int32)[None, :]
    word_of = jnp.zeros((m, capacity), jnp.int32)  # word holding slot k
    before = jnp.zeros((m, capacity), jnp.int32)  # set bits in the words before it
    word = jnp.broadcast_to(words[:, :1], (m, capacity))
    total = counts[:, :1]
    for i in range(1, nw):
        here = k >= total
        word_of = jnp.where(here, i, word_of)
        before = jnp.where(here, total, before)
        word = jnp.where(here, words[:, i:i + 1], word)
        total = total + counts[:, i:i + 1]
    rank = (k - before).astype(jnp.uint32)
    pos = jnp.zeros((m, capacity), jnp.uint32)  # largest q with popcount(bits below q) <= rank
    for step in (16, 8, 4, 2, 1):
        q = pos + step
        below = word & ((jnp.uint32(1) << q) - jnp.uint32(1))
        pos = jnp.where(jax.lax.population_count(below) <= rank, q, pos)
    j = jnp.minimum(word_of * 32 + pos.astype(jnp.int32), c - 1)
    out = jnp.take_along_axis(cand, j, axis=1)
    return jnp.where(k < total, out, pad).astype(jnp.int32), total[:, 0]
