"""The thesis scenario (§5.4): random rectangular obstacles of random count, size and position.

Jumanji-style generator: ``RandomObstacles(...)(key) -> Map``. Obstacles are cell-aligned
boxes labelled OBJECT; the map border is the wall. Obstacles within ``clear_radius`` of the
start or the goal are dropped. ``tries`` candidate maps are drawn at once and the first whose
start and goal are connected (checked on-device, conservatively) is kept; if none is, the map
without obstacles is returned (bounded: no rejection loop).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxnav import geometry
from jaxnav.grid import connected
from jaxnav.types import OBJECT, Map, pad_boxes


def rasterize(boxes_cells: jax.Array, labels: jax.Array, valid: jax.Array, height: int, width: int) -> jax.Array:
    """int8 grid [H, W] of cell-aligned boxes [K, 4] given in cells (x0, y0, x1, y1).

    A cell takes the largest label of the boxes covering it. Written as two small matmuls
    (rows × columns interval masks) instead of a [K, H, W] mask.
    """
    xs = jnp.arange(width)
    ys = jnp.arange(height)
    mx = ((xs[None, :] >= boxes_cells[:, 0:1]) & (xs[None, :] < boxes_cells[:, 2:3])).astype(jnp.float32)  # [K, W]
    my = ((ys[None, :] >= boxes_cells[:, 1:2]) & (ys[None, :] < boxes_cells[:, 3:4])).astype(jnp.float32)  # [K, H]
    grid = jnp.zeros((height, width), jnp.int8)
    for lab in (1, 2):
        sel = (valid & (labels == lab)).astype(jnp.float32)[:, None]
        cover = (my * sel).T @ mx  # [H, W]
        grid = jnp.where(cover > 0.5, jnp.int8(lab), grid)
    return grid


@dataclass(frozen=True)
class RandomObstacles:
    """Random rectangular objects on an empty walled map (the thesis scenario).

    Sizes are in cells; ``start``/``goal`` in metres. ``coarsen`` is the block size of the
    connectivity check (SPEC §1: checked on-device by a flood fill).
    """

    width: int = 250
    height: int = 250
    resolution: float = 1.0
    n_min: int = 10
    n_max: int = 30
    size_min: int = 4
    size_max: int = 20
    start: tuple[float, float] = (10.0, 10.0)
    goal: tuple[float, float] = (240.0, 240.0)
    clear_radius: float = 6.0
    robot_radius: float = 0.5
    tries: int = 3
    coarsen: int = 4

    @property
    def max_boxes(self) -> int:
        return self.n_max + (-self.n_max) % 8

    def candidate(self, key: jax.Array) -> Map:
        """One map with no connectivity guarantee."""
        k_n, k_w, k_h, k_x, k_y = jax.random.split(key, 5)
        k = self.n_max
        n = jax.random.randint(k_n, (), self.n_min, self.n_max + 1)
        w = jax.random.randint(k_w, (k,), self.size_min, self.size_max + 1)
        h = jax.random.randint(k_h, (k,), self.size_min, self.size_max + 1)
        x0 = jax.random.randint(k_x, (k,), 0, self.width - w + 1)
        y0 = jax.random.randint(k_y, (k,), 0, self.height - h + 1)
        cells = jnp.stack([x0, y0, x0 + w, y0 + h], axis=-1)
        boxes = cells.T.astype(jnp.float32) * self.resolution  # [4, K]
        start = jnp.array(self.start, jnp.float32)
        goal = jnp.array(self.goal, jnp.float32)
        all_valid = jnp.ones((k,), bool)
        valid = (jnp.arange(k) < n)
        valid &= geometry.point_box_distance(start, boxes, all_valid) > self.clear_radius
        valid &= geometry.point_box_distance(goal, boxes, all_valid) > self.clear_radius
        labels = jnp.full((k,), OBJECT, jnp.int8)
        grid = rasterize(cells, labels, valid, self.height, self.width)
        return Map(grid=grid, boxes=boxes, box_label=labels, box_valid=valid, start=start, goal=goal)

    def __call__(self, key: jax.Array) -> Map:
        cands = jax.vmap(self.candidate)(jax.random.split(key, self.tries))
        ok = jax.vmap(lambda m: connected(m.grid, m.start, m.goal, self.resolution, self.robot_radius, self.coarsen))(cands)
        pick = jnp.argmax(ok)
        m = jax.tree.map(lambda x: x[pick], cands)
        any_ok = jnp.any(ok)
        return pad_boxes(m.replace(box_valid=m.box_valid & any_ok, grid=jnp.where(any_ok, m.grid, jnp.int8(0))))
