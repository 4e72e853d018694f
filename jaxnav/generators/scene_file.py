"""Fixed scenes loaded from plain-text occupancy files (SPEC §1 "Map generators: fixed scenes
loaded from scenes/ files").

A scene file is a header of ``key: value`` lines followed by a ``map:`` block::

    # comment lines start with '#' (only before ``map:``)
    jaxnav-scene: 1            # required version line
    name: office               # optional, defaults to the file stem
    resolution: 0.5            # metres per cell (required)
    start: 1.25 1.25           # metres (x y); optional if the map has an 'S' cell
    goal: 14.0 9.0             # metres (x y); optional if the map has a 'G' cell
    max_steps: 400             # optional EnvParams overrides (see PARAM_KEYS)
    map:
    ####################
    #S.....o...........#
    ...

Map characters: ``.`` free, ``#`` wall, ``o`` object, ``S`` start cell, ``G`` goal cell (both
free; the position is the cell centre). Rows must have equal length; the LAST text row is grid
row 0 (y grows upward), so cell (row i, col j) covers [j*res, (j+1)*res) x [i*res, (i+1)*res).
Inside the map block lines are literal (a line starting with '#' is a row of wall cells);
trailing whitespace and trailing blank lines are ignored. The outside of the grid counts as
wall. Loading is host-side NumPy; ``scene_map`` / ``FixedScene`` turn a scene into a
``jaxnav.types.Map``. Full format description: scenes/README.md.
"""
from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.types import FREE, OBJECT, WALL, EnvParams, Map, pad_boxes

FORMAT_VERSION = 1
CELL_CHARS = {".": FREE, "#": WALL, "o": OBJECT, "S": FREE, "G": FREE}
PARAM_KEYS = ("robot_radius", "step_length", "max_range", "min_range", "d_col", "d_cozy", "d_warn", "d_win", "max_steps")
HEADER_KEYS = ("jaxnav-scene", "name", "resolution", "start", "goal") + PARAM_KEYS


class SceneError(ValueError):
    """A malformed scene file; the message reads ``path:line: what is wrong``."""

    def __init__(self, path: str | os.PathLike, line: int | None, msg: str):
        self.path, self.line, self.msg = str(path), line, msg
        super().__init__(f"{path}:{line}: {msg}" if line is not None else f"{path}: {msg}")


@dataclasses.dataclass(frozen=True, eq=False)
class SceneData:
    """A parsed scene: grid (row 0 = bottom), resolution, start/goal in metres, EnvParams overrides."""

    grid: np.ndarray  # int8 [H, W]: FREE / WALL / OBJECT
    resolution: float  # metres per cell
    start: np.ndarray  # float32 [2] (x, y) metres
    goal: np.ndarray  # float32 [2] (x, y) metres
    name: str
    path: str
    params: dict[str, Any]  # EnvParams overrides from the header (keys in PARAM_KEYS)

    @property
    def height(self) -> int:
        return int(self.grid.shape[0])

    @property
    def width(self) -> int:
        return int(self.grid.shape[1])


def _number(path: str, lineno: int, key: str, text: str, integer: bool = False) -> float | int:
    """Parse one finite number (an integer for ``integer``) or raise SceneError."""
    try:
        value = int(text) if integer else float(text)
    except ValueError:
        kind = "an integer" if integer else "a number"
        raise SceneError(path, lineno, f"bad number for '{key}': {text!r} is not {kind}") from None
    if not math.isfinite(value):
        raise SceneError(path, lineno, f"bad number for '{key}': {text!r} is not finite")
    return value


def _point(path: str, lineno: int, key: str, text: str) -> np.ndarray:
    """Parse an ``x y`` pair of metres."""
    parts = text.split()
    if len(parts) != 2:
        raise SceneError(path, lineno, f"'{key}' needs two numbers 'x y' (metres), got {text!r}")
    return np.array([_number(path, lineno, key, p) for p in parts], np.float32)


def _parse_header(path: str, lines: list[str]) -> tuple[dict[str, tuple[int, str]], int]:
    """Collect ``key -> (line number, value)`` up to ``map:``; return them and the ``map:`` line index."""
    header: dict[str, tuple[int, str]] = {}
    for idx, raw in enumerate(lines):
        lineno = idx + 1
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        key, sep, value = text.partition(":")
        key, value = key.strip(), value.strip()
        if not sep:
            raise SceneError(path, lineno, f"expected 'key: value' or 'map:', got {text!r}")
        if key == "map":
            if value:
                raise SceneError(path, lineno, "'map:' must be alone on its line; the map rows follow it")
            return header, idx
        if key not in HEADER_KEYS:
            raise SceneError(path, lineno, f"unknown header key '{key}'; allowed keys: {', '.join(HEADER_KEYS)}")
        if key in header:
            raise SceneError(path, lineno, f"duplicate header key '{key}' (first given on line {header[key][0]})")
        if not value:
            raise SceneError(path, lineno, f"header key '{key}' has no value")
        header[key] = (lineno, value)
    raise SceneError(path, max(len(lines), 1), "missing 'map:' section")


def _parse_map(path: str, lines: list[str], first: int, map_lineno: int):
    """Parse the map rows ``lines[first:]``; return grid (row 0 = bottom) and the S / G cells."""
    rows = [ln.rstrip() for ln in lines[first:]]
    while rows and not rows[-1]:
        rows.pop()
    if not rows:
        raise SceneError(path, map_lineno, "empty map: no rows after 'map:'")
    width, height = len(rows[0]), len(rows)
    grid = np.zeros((height, width), np.int8)
    marks: dict[str, tuple[int, int, int]] = {}  # char -> (line, row, col)
    for k, row in enumerate(rows):
        lineno = first + k + 1
        if len(row) != width:
            raise SceneError(path, lineno, f"map row has {len(row)} cells, expected {width}")
        i = height - 1 - k
        for j, ch in enumerate(row):
            if ch not in CELL_CHARS:
                raise SceneError(
                    path, lineno, f"unknown map character {ch!r} in column {j + 1}; allowed: {' '.join(CELL_CHARS)}"
                )
            if ch in "SG":
                if ch in marks:
                    raise SceneError(path, lineno, f"second '{ch}' cell (first on line {marks[ch][0]})")
                marks[ch] = (lineno, i, j)
            grid[i, j] = CELL_CHARS[ch]
    return grid, marks


def _place(path, header, marks, key, char, grid, res, map_lineno) -> np.ndarray:
    """Resolve start/goal from the header or the S/G cell and check it lies in a free cell."""
    if key in header and char in marks:
        raise SceneError(
            path, marks[char][0], f"{key} given twice: header line {header[key][0]} and a '{char}' cell"
        )
    if key in header:
        lineno, value = header[key]
        point = _point(path, lineno, key, value)
    elif char in marks:
        lineno, i, j = marks[char]
        return np.array([(j + 0.5) * res, (i + 0.5) * res], np.float32)
    else:
        raise SceneError(path, map_lineno, f"missing {key}: no '{key}:' header line and no '{char}' cell in the map")
    h, w = grid.shape
    x, y = float(point[0]), float(point[1])
    if not (0.0 <= x < w * res and 0.0 <= y < h * res):
        raise SceneError(path, lineno, f"{key} ({x:g}, {y:g}) is outside the map [0, {w * res:g}) x [0, {h * res:g})")
    if grid[int(y // res), int(x // res)] != FREE:
        raise SceneError(path, lineno, f"{key} ({x:g}, {y:g}) is inside an occupied cell")
    return point


def load_scene(path: str | os.PathLike, max_boxes: int | None = None) -> SceneData:
    """Load a scene file; with ``max_boxes`` also check that its box decomposition fits."""
    path_s = str(path)
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(path_s, None, f"cannot read scene file: {e}") from None
    lines = text.splitlines()
    header, map_idx = _parse_header(path_s, lines)
    map_lineno = map_idx + 1
    if "jaxnav-scene" not in header:
        raise SceneError(path_s, 1, f"missing version line 'jaxnav-scene: {FORMAT_VERSION}' before 'map:'")
    ver_line, ver = header["jaxnav-scene"]
    if ver != str(FORMAT_VERSION):
        raise SceneError(path_s, ver_line, f"unsupported format version {ver!r}, expected {FORMAT_VERSION}")
    if "resolution" not in header:
        raise SceneError(path_s, map_lineno, "missing header key 'resolution' before 'map:'")
    res_line, res_text = header["resolution"]
    res = float(_number(path_s, res_line, "resolution", res_text))
    if res <= 0:
        raise SceneError(path_s, res_line, f"resolution must be > 0, got {res_text}")
    params: dict[str, Any] = {}
    for key in PARAM_KEYS:
        if key in header:
            lineno, value = header[key]
            params[key] = _number(path_s, lineno, key, value, integer=key == "max_steps")
            if params[key] < 0 or (key == "max_steps" and params[key] == 0):
                raise SceneError(path_s, lineno, f"'{key}' must be {'> 0' if key == 'max_steps' else '>= 0'}")
    grid, marks = _parse_map(path_s, lines, map_idx + 1, map_lineno)
    start = _place(path_s, header, marks, "start", "S", grid, res, map_lineno)
    goal = _place(path_s, header, marks, "goal", "G", grid, res, map_lineno)
    name = header["name"][1] if "name" in header else Path(path).stem
    scene = SceneData(grid=grid, resolution=res, start=start, goal=goal, name=name, path=path_s, params=params)
    if max_boxes is not None:
        k = len(grid_to_boxes(grid, res)[1])
        if k > max_boxes:
            raise SceneError(path_s, map_lineno, f"map decomposes into {k} boxes, more than max_boxes={max_boxes}")
    return scene


def grid_to_boxes(grid: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy exact cover of the occupied cells by same-label rectangles (right first, then up)."""
    grid = np.asarray(grid)
    h, w = grid.shape
    used = grid == FREE
    boxes, labels = [], []
    for i in range(h):
        for j in range(w):
            if used[i, j]:
                continue
            label = grid[i, j]
            j2 = j + 1
            while j2 < w and not used[i, j2] and grid[i, j2] == label:
                j2 += 1
            i2 = i + 1
            while i2 < h and not used[i2, j:j2].any() and (grid[i2, j:j2] == label).all():
                i2 += 1
            used[i:i2, j:j2] = True
            boxes.append((j * resolution, i * resolution, j2 * resolution, i2 * resolution))
            labels.append(label)
    return np.array(boxes, np.float32).reshape(-1, 4), np.array(labels, np.int8)


def scene_map(scene: SceneData, max_boxes: int | None = None) -> Map:
    """Build the ``Map`` of a scene, padding the box list with invalid zero boxes to ``max_boxes``."""
    boxes, labels = grid_to_boxes(scene.grid, scene.resolution)
    k = len(labels)
    valid = np.ones(k, bool)
    if max_boxes is not None:
        if k > max_boxes:
            raise SceneError(scene.path, None, f"map decomposes into {k} boxes, more than max_boxes={max_boxes}")
        pad = max_boxes - k
        boxes = np.concatenate([boxes, np.zeros((pad, 4), np.float32)])
        labels = np.concatenate([labels, np.zeros(pad, np.int8)])
        valid = np.concatenate([valid, np.zeros(pad, bool)])
    return Map(
        grid=jnp.asarray(scene.grid, jnp.int8),
        boxes=jnp.asarray(boxes.T, jnp.float32),  # [4, K] structure-of-arrays (types.Map)
        box_label=jnp.asarray(labels, jnp.int8),
        box_valid=jnp.asarray(valid, bool),
        start=jnp.asarray(scene.start, jnp.float32),
        goal=jnp.asarray(scene.goal, jnp.float32),
    )


def scene_env_params(scene: SceneData, params: EnvParams | None = None) -> EnvParams:
    """``params`` (default EnvParams()) with the scene's resolution and header overrides applied."""
    return (params if params is not None else EnvParams()).replace(resolution=scene.resolution, **scene.params)


class FixedScene:
    """Jumanji-style generator that returns the same scene map for every key (jit/vmap safe)."""

    def __init__(self, scene: str | os.PathLike | SceneData, max_boxes: int | None = None):
        self.scene = scene if isinstance(scene, SceneData) else load_scene(scene, max_boxes)
        m = scene_map(self.scene, max_boxes)
        self._map = jax.tree.map(np.asarray, m if max_boxes is not None else pad_boxes(m))
        self.width, self.height = self.scene.width, self.scene.height  # grid cells
        self.resolution = self.scene.resolution

    @property
    def max_boxes(self) -> int:
        """K, the length of the (possibly padded) box list."""
        return int(self._map.boxes.shape[1])

    def env_params(self, params: EnvParams | None = None) -> EnvParams:
        """EnvParams with this scene's resolution and overrides."""
        return scene_env_params(self.scene, params)

    def __call__(self, key: jax.Array) -> Map:
        """The scene's map; the key is ignored (under vmap the leaves broadcast to the batch)."""
        del key
        return jax.tree.map(jnp.asarray, self._map)
