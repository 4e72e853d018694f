"""Mazes and halls-with-blind-corners on a lattice of rooms (SPEC §1 "Map generators").

Both start from a random spanning tree of an ``nx × ny`` lattice of rooms (a randomized
depth-first search run for exactly ``2·nx·ny`` steps in a ``lax.scan``: bounded, and every room
is reached, so start and goal are always connected):

- ``maze``: walls between rooms joined in the tree are removed (corridors ``cell - wall`` wide).
- ``halls``: rooms keep their walls; each tree edge (and each other wall with probability
  ``extra_door``) gets a doorway of ``door`` cells at a random offset, so the robot meets blind
  corners at every door; random objects stand in the rooms. Doors could be blocked by objects,
  so halls are still checked by the flood fill, with the map without objects as the fallback.

Walls are boxes of thickness ``wall`` cells on the lines ``x = i·cell`` (vertical) and
``y = j·cell`` (horizontal); the map border is the outer wall. Start: centre of room (0, 0);
goal: centre of room (nx-1, ny-1).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxnav.grid import connected
from jaxnav.generators.random_obstacles import rasterize
from jaxnav.types import OBJECT, WALL, Map, pad_boxes


def spanning_tree(key: jax.Array, nx: int, ny: int) -> tuple[jax.Array, jax.Array]:
    """Random DFS spanning tree of the lattice. Returns (open_v [nx-1, ny], open_h [nx, ny-1]):
    open_v[i, j] joins rooms (i, j) and (i+1, j); open_h[i, j] joins (i, j) and (i, j+1)."""
    c = nx * ny
    nbr_d = jnp.array([[1, 0], [-1, 0], [0, 1], [0, -1]])

    def step(carry, k):
        visited, stack, sp, ov, oh = carry
        cur = stack[jnp.maximum(sp - 1, 0)]
        ci, cj = cur // ny, cur % ny
        ni, nj = ci + nbr_d[:, 0], cj + nbr_d[:, 1]
        inside = (ni >= 0) & (ni < nx) & (nj >= 0) & (nj < ny)
        nid = jnp.clip(ni, 0, nx - 1) * ny + jnp.clip(nj, 0, ny - 1)
        cand = inside & ~visited[nid] & (sp > 0)
        score = jnp.where(cand, jax.random.uniform(k, (4,)), -1.0)
        d = jnp.argmax(score)
        go = cand[d]
        nxt = nid[d]
        visited = visited.at[nxt].set(visited[nxt] | go)
        stack = stack.at[sp].set(jnp.where(go, nxt, stack[jnp.minimum(sp, c - 1)]), mode="drop")
        sp = jnp.where(go, sp + 1, jnp.maximum(sp - 1, 0))
        vi, vj = jnp.minimum(ci, ni[d]), cj
        hi, hj = ci, jnp.minimum(cj, nj[d])
        ov = jnp.where(go & (d < 2), ov.at[jnp.clip(vi, 0, nx - 2), vj].set(True), ov) if nx > 1 else ov
        oh = jnp.where(go & (d >= 2), oh.at[hi, jnp.clip(hj, 0, ny - 2)].set(True), oh) if ny > 1 else oh
        return (visited, stack, sp, ov, oh), None

    visited = jnp.zeros((c,), bool).at[0].set(True)
    stack = jnp.zeros((c,), jnp.int32)
    init = (visited, stack, jnp.int32(1), jnp.zeros((max(nx - 1, 0), ny), bool), jnp.zeros((nx, max(ny - 1, 0)), bool))
    (_, _, _, ov, oh), _ = jax.lax.scan(step, init, jax.random.split(key, 2 * c))
    return ov, oh


@dataclass(frozen=True)
class Lattice:
    """Maze (``mode="maze"``) or halls and blind corners (``mode="halls"``); sizes in cells."""

    mode: str = "maze"
    nx: int = 8
    ny: int = 8
    cell: int = 8
    wall: int = 2
    door: int = 4
    extra_door: float = 0.15
    n_objects: int = 0
    object_min: int = 2
    object_max: int = 5
    resolution: float = 1.0
    robot_radius: float = 0.5
    tries: int = 2

    def __post_init__(self):
        if self.mode not in ("maze", "halls"):
            raise ValueError(f"Lattice.mode={self.mode!r}: allowed values are 'maze', 'halls'")
        if self.mode == "halls" and self.door > self.cell - self.wall:
            raise ValueError(f"Lattice.door={self.door} must be <= cell - wall = {self.cell - self.wall}")

    @property
    def width(self) -> int:
        return self.nx * self.cell

    @property
    def height(self) -> int:
        return self.ny * self.cell

    @property
    def n_walls(self) -> int:
        return (self.nx - 1) * self.ny + self.nx * (self.ny - 1)

    @property
    def max_boxes(self) -> int:
        per = 2 if self.mode == "halls" else 1
        k = per * self.n_walls + self.n_objects
        return k + (-k) % 8

    def _room_centre(self, i: int, j: int) -> jax.Array:
        lo_x = i * self.cell + (self.wall if i > 0 else 0)
        lo_y = j * self.cell + (self.wall if j > 0 else 0)
        return jnp.array([(lo_x + (i + 1) * self.cell) / 2, (lo_y + (j + 1) * self.cell) / 2], jnp.float32) * self.resolution

    def _walls(self, key: jax.Array, ov: jax.Array, oh: jax.Array):
        """Wall boxes in cells [n, 4] and validity, two boxes per wall in halls mode."""
        c, t, w, h = self.cell, self.wall, self.width, self.height
        vi, vj = jnp.meshgrid(jnp.arange(1, self.nx), jnp.arange(self.ny), indexing="ij")
        v = jnp.stack([vi * c, vj * c, vi * c + t, jnp.minimum((vj + 1) * c + t, h)], -1).reshape(-1, 4)
        hi, hj = jnp.meshgrid(jnp.arange(self.nx), jnp.arange(1, self.ny), indexing="ij")
        hb = jnp.stack([hi * c, hj * c, jnp.minimum((hi + 1) * c + t, w), hj * c + t], -1).reshape(-1, 4)
        boxes = jnp.concatenate([v, hb])
        is_v = jnp.arange(boxes.shape[0]) < v.shape[0]
        tree = jnp.concatenate([ov.reshape(-1), oh.reshape(-1)])
        if self.mode == "maze":
            return boxes, ~tree
        k_extra, k_off = jax.random.split(key)
        door = tree | jax.random.bernoulli(k_extra, self.extra_door, tree.shape)
        span_lo = jnp.where(is_v, boxes[:, 1], boxes[:, 0]) + t
        off = jax.random.randint(k_off, tree.shape, 0, c - t - self.door + 1)
        gap_lo = span_lo + off
        gap_hi = gap_lo + self.door
        first = jnp.where(is_v[:, None], boxes.at[:, 3].set(jnp.where(door, gap_lo, boxes[:, 3])),
                          boxes.at[:, 2].set(jnp.where(door, gap_lo, boxes[:, 2])))
        second = jnp.where(is_v[:, None], boxes.at[:, 1].set(gap_hi), boxes.at[:, 0].set(gap_hi))
        return jnp.concatenate([first, second]), jnp.concatenate([jnp.ones_like(door), door])

    def candidate(self, key: jax.Array) -> Map:
        k_tree, k_walls, k_obj = jax.random.split(key, 3)
        ov, oh = spanning_tree(k_tree, self.nx, self.ny)
        cells, valid = self._walls(k_walls, ov, oh)
        labels = jnp.full((cells.shape[0],), WALL, jnp.int8)
        start = self._room_centre(0, 0)
        goal = self._room_centre(self.nx - 1, self.ny - 1)
        if self.n_objects:
            k1, k2, k3, k4 = jax.random.split(k_obj, 4)
            n = self.n_objects
            ow = jax.random.randint(k1, (n,), self.object_min, self.object_max + 1)
            oh_ = jax.random.randint(k2, (n,), self.object_min, self.object_max + 1)
            ox = jax.random.randint(k3, (n,), 0, self.width - ow + 1)
            oy = jax.random.randint(k4, (n,), 0, self.height - oh_ + 1)
            obj = jnp.stack([ox, oy, ox + ow, oy + oh_], -1)
            centre = (obj[:, :2] + obj[:, 2:]) / 2 * self.resolution
            away = (jnp.linalg.norm(centre - start, axis=-1) > self.cell * self.resolution / 2) & \
                   (jnp.linalg.norm(centre - goal, axis=-1) > self.cell * self.resolution / 2)
            cells = jnp.concatenate([cells, obj])
            valid = jnp.concatenate([valid, away])
            labels = jnp.concatenate([labels, jnp.full((n,), OBJECT, jnp.int8)])
        grid = rasterize(cells, labels, valid, self.height, self.width)
        return Map(grid=grid, boxes=cells.T.astype(jnp.float32) * self.resolution, box_label=labels,
                   box_valid=valid, start=start, goal=goal)

    def __call__(self, key: jax.Array) -> Map:
        if self.n_objects == 0:  # connected by construction (spanning tree)
            return pad_boxes(self.candidate(key))
        cands = jax.vmap(self.candidate)(jax.random.split(key, self.tries))
        ok = jax.vmap(lambda m: connected(m.grid, m.start, m.goal, self.resolution, self.robot_radius))(cands)
        m = jax.tree.map(lambda x: x[jnp.argmax(ok)], cands)
        is_obj = m.box_label == OBJECT
        valid = jnp.where(jnp.any(ok), m.box_valid, m.box_valid & ~is_obj)
        grid = jnp.where(jnp.any(ok), m.grid, jnp.where(m.grid == OBJECT, jnp.int8(0), m.grid))
        return pad_boxes(m.replace(box_valid=valid, grid=grid))
