"""A mixed-family map batch (issue 16, "Map families": the ``mixed`` training setup).

``Mixed(parts)`` draws a batch of maps from several generators at once by a **static split of the
batch**: ``batch(key, n)`` gives part ``i`` a fixed number of robots (``counts(n)``, proportional
to the weights), runs that part's generator under its own ``vmap`` at its own shapes, pads every
map to the common shape and concatenates. No ``lax.switch`` over generators under ``vmap`` (which
would run every generator for every robot).

Padding keeps the world exact: a smaller map is placed at the origin of the common grid, the
cells beyond it become WALL, and two WALL boxes (the strips right of and above the map) make the
box list agree with the grid, so rays, collisions and the belief see the old border where it was.
Box lists are padded with invalid boxes to the largest part's count (a multiple of 8).

``Mixed(key)`` (one map, for ``NavEnv.reset``) draws the part with probability proportional to
its weight with one ``lax.switch``: fine for a single map, but under ``vmap`` every part runs, so
the learners draw their batches with ``batch`` (``NavEnv.reset_batch``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.types import BOX_MULTIPLE, WALL, Map


@dataclass(frozen=True)
class Mixed:
    """Maps of several generators in one batch (see the module docstring).

    ``parts``: ``((name, generator, weight), ...)``; ``shapes``: each part's grid shape (H, W) and
    ``boxes`` its box count K, both static (``Mixed.of`` measures them with ``jax.eval_shape``).
    """

    parts: tuple
    shapes: tuple
    boxes: tuple
    resolution: float = 1.0

    @classmethod
    def of(cls, parts, resolution: float = 1.0) -> "Mixed":
        parts = tuple((str(n), g, float(w)) for n, g, w in parts)
        if not parts:
            raise ValueError("Mixed(parts): need at least one (name, generator, weight)")
        for n, _, w in parts:
            if not w > 0:
                raise ValueError(f"Mixed part {n!r}: weight={w}: must be > 0")
        shapes, boxes = [], []
        for _, g, _ in parts:
            m = jax.eval_shape(g, jax.random.PRNGKey(0))
            shapes.append(tuple(int(s) for s in m.grid.shape))
            boxes.append(int(m.boxes.shape[-1]))
        return cls(parts=parts, shapes=tuple(shapes), boxes=tuple(boxes), resolution=float(resolution))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _, _ in self.parts)

    @property
    def shape(self) -> tuple[int, int]:
        """The common grid shape: the largest height and width of the parts."""
        return max(h for h, _ in self.shapes), max(w for _, w in self.shapes)

    @property
    def max_boxes(self) -> int:
        """The common box count: the largest part's boxes plus the two padding strips, to a multiple of 8."""
        k = max(self.boxes) + 2
        return k + (-k) % BOX_MULTIPLE

    def counts(self, n: int) -> tuple[int, ...]:
        """Robots per part for a batch of ``n``: proportional to the weights, largest remainders
        first (static; every part gets at least one robot when ``n`` >= the number of parts)."""
        w = np.array([p[2] for p in self.parts], np.float64)
        exact = n * w / w.sum()
        c = np.floor(exact).astype(int)
        if n >= len(c):
            c = np.maximum(c, 1)
        while c.sum() > n:
            c[np.argmax(c)] -= 1
        order = np.argsort(-(exact - np.floor(exact)), kind="stable")
        i = 0
        while c.sum() < n:
            c[order[i % len(c)]] += 1
            i += 1
        return tuple(int(x) for x in c)

    def pad(self, m: Map) -> Map:
        """One map of a part, padded to the common shape and box count (module docstring)."""
        H, W = self.shape
        h, w = m.grid.shape
        res = self.resolution
        grid = jnp.full((H, W), WALL, m.grid.dtype).at[:h, :w].set(m.grid)
        strips = np.array([[w, 0, W, H], [0, h, w, H]], np.float32).T * res  # [4, 2] right, top
        strip_valid = np.array([w < W, h < H])
        k = self.max_boxes - m.boxes.shape[-1] - 2
        boxes = jnp.concatenate([m.boxes, jnp.asarray(strips), jnp.zeros((4, k), m.boxes.dtype)], axis=1)
        label = jnp.concatenate([m.box_label, jnp.full((2,), WALL, m.box_label.dtype),
                                 jnp.zeros((k,), m.box_label.dtype)])
        valid = jnp.concatenate([m.box_valid, jnp.asarray(strip_valid), jnp.zeros((k,), bool)])
        return m.replace(grid=grid, boxes=boxes, box_label=label, box_valid=valid)

    def batch(self, key: jax.Array, n: int) -> Map:
        """``n`` maps [n]: part ``i`` fills ``counts(n)[i]`` consecutive rows (static split)."""
        out = []
        for (_, g, _), c, k in zip(self.parts, self.counts(n), jax.random.split(key, len(self.parts))):
            if c:
                out.append(jax.vmap(lambda kk, g=g: self.pad(g(kk)))(jax.random.split(k, c)))
        return jax.tree.map(lambda *xs: jnp.concatenate(xs), *out)

    def family(self, n: int) -> np.ndarray:
        """int [n]: the part index of each row of ``batch(key, n)``."""
        return np.repeat(np.arange(len(self.parts)), self.counts(n))

    def __call__(self, key: jax.Array) -> Map:
        k_part, k_map = jax.random.split(key)
        w = jnp.array([p[2] for p in self.parts], jnp.float32)
        i = jax.random.choice(k_part, len(self.parts), p=w / jnp.sum(w))
        branches: list[Callable] = [lambda k, g=g: self.pad(g(k)) for _, g, _ in self.parts]
        return jax.lax.switch(i, branches, k_map)
