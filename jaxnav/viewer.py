"""Headless matplotlib rendering of jaxnav maps, robots, paths and learning curves (Jumanji viewer style).

Every function takes ONE map / robot (numpy or jax arrays, converted with ``np.asarray``); index a
batch first (``jax.tree.map(lambda a: a[i], batched_map)``). Figures are built with
``matplotlib.figure.Figure`` + ``FigureCanvasAgg``, never pyplot, so this is thread-safe and needs no display.
"""
from __future__ import annotations

import math
import os
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from jaxnav.types import FREE, OBJECT, RAY_OFFSETS_DEG, WALL, Map

CELL_COLORS = {FREE: "#ffffff", WALL: "#404040", OBJECT: "#c0702a"}  # free white, wall dark grey, object orange-brown
RAY_COLORS = {WALL: "#1f4fd0", OBJECT: "#e07000", FREE: "#9a9a9a"}  # hit wall / hit object / nothing in range
PATH_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
_CMAP = ListedColormap([CELL_COLORS[FREE], CELL_COLORS[WALL], CELL_COLORS[OBJECT]])


def _new_fig(w: float, h: float) -> Figure:
    """A pyplot-free figure with an Agg canvas attached."""
    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path, dpi: int):
    """Save ``fig`` to ``path`` (creating parent dirs) and return ``path``."""
    parent = os.path.dirname(os.fspath(path))
    if parent:
        os.makedirs(parent, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def _one_grid(m: Map) -> np.ndarray:
    """The [H, W] grid of ONE map; raises on a batched map."""
    grid = np.asarray(m.grid)
    if grid.ndim != 2:
        raise ValueError(f"viewer takes ONE map, got grid of shape {grid.shape}; index the batch first")
    return grid


def draw_map(ax, m: Map, resolution: float, show_start_goal: bool = True) -> None:
    """Draw the occupancy grid (origin lower, extent in metres), start (red triangle) and goal (green circle)."""
    grid = _one_grid(m)
    h, w = grid.shape
    ext = (0.0, w * resolution, 0.0, h * resolution)
    ax.imshow(grid, cmap=_CMAP, vmin=-0.5, vmax=2.5, origin="lower", extent=ext, interpolation="nearest")
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_aspect("equal")
    if show_start_goal:
        s, g = np.asarray(m.start), np.asarray(m.goal)
        ax.plot(*s, marker="^", color="red", markersize=10, markeredgecolor="k", linestyle="none", zorder=5)
        ax.plot(*g, marker="o", color="limegreen", markersize=10, markeredgecolor="k", linestyle="none", zorder=5)


def draw_robot(ax, pos, theta, radius, readings=None, max_range=None, labels=None) -> None:
    """Draw the robot disc with a heading tick and, if given, its rays from the rim coloured by hit label
    (9 readings: the thesis layout; n others: n rays evenly around)."""
    pos, theta = np.asarray(pos, float).reshape(2), float(np.asarray(theta))
    if readings is not None:
        readings = np.asarray(readings, float).reshape(-1)
        if labels is not None:
            hit = np.asarray(labels).reshape(-1)
        elif max_range is not None:
            hit = np.where(readings < max_range, WALL, FREE)  # label unknown: draw any in-range hit as a wall hit
        else:
            hit = np.full(readings.shape, WALL)
        offsets = RAY_OFFSETS_DEG if readings.size == len(RAY_OFFSETS_DEG) else np.arange(readings.size) * 360.0 / readings.size
        for off, r, lab in zip(np.deg2rad(offsets), readings, hit):
            u = np.array([math.cos(theta + off), math.sin(theta + off)])
            a, b = pos + radius * u, pos + (radius + r) * u
            col = RAY_COLORS.get(int(lab), RAY_COLORS[WALL])
            ax.plot([a[0], b[0]], [a[1], b[1]], color=col, lw=1.2, ls="-" if lab else "--", zorder=6)
            if lab:
                ax.plot(*b, marker="x", color=col, markersize=5, zorder=6)
    ax.add_patch(Circle(tuple(pos), radius, facecolor="#8ecae6", edgecolor="#023047", lw=1.5, zorder=7))
    tip = pos + radius * np.array([math.cos(theta), math.sin(theta)])
    ax.plot([pos[0], tip[0]], [pos[1], tip[1]], color="#023047", lw=2, zorder=8)


def draw_path(ax, xy, color, label=None) -> None:
    """Draw a trajectory [T, 2] (metres) as a line with a dot at its end."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.8, label=label, zorder=4)
    if len(xy):
        ax.plot(*xy[-1], marker=".", color=color, markersize=8, zorder=4)


def _draw_paths(ax, paths) -> bool:
    """Draw a list of [T,2] arrays or (array[, color[, label]]) tuples; True if any has a label."""
    any_label = False
    for k, p in enumerate(paths or ()):
        xy, color, label = (tuple(p) + (None, None))[:3] if isinstance(p, tuple) else (p, None, None)
        draw_path(ax, xy, color or PATH_COLORS[k % len(PATH_COLORS)], label)
        any_label |= label is not None
    return any_label


def _map_panel(ax, m, resolution, paths=None, pos=None, theta=None, radius=0.5, readings=None, labels=None,
               max_range=None, title=None) -> None:
    """Map + paths + optional robot on one axes."""
    draw_map(ax, m, resolution)
    has_legend = _draw_paths(ax, paths)
    if pos is not None:
        draw_robot(ax, pos, 0.0 if theta is None else theta, radius, readings, max_range, labels)
    if has_legend:
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    if title:
        ax.set_title(title)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def render_png(path, m: Map, resolution: float, pos=None, theta=None, radius=0.5, readings=None, labels=None,
               max_range=None, paths=None, title=None, dpi=120):
    """Render ONE map with an optional robot, rays and paths to a PNG; returns ``path``."""
    h, w = _one_grid(m).shape
    fig = _new_fig(min(10.0, 2.0 + 6.0 * w / max(h, w)), min(10.0, 1.5 + 6.0 * h / max(h, w)))
    _map_panel(fig.add_subplot(1, 1, 1), m, resolution, paths, pos, theta, radius, readings, labels, max_range, title)
    fig.tight_layout()
    return _save(fig, path, dpi)


def render_grid_png(path, panels: Sequence[dict], resolution: float, ncols=2, title=None, dpi=120):
    """Several maps side by side; each panel is a dict with keys m, paths, title (and optionally pos, theta, radius, readings, labels, max_range)."""
    n = len(panels)
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols)
    fig = _new_fig(4.5 * ncols, 4.2 * nrows + (0.4 if title else 0.0))
    for k, p in enumerate(panels):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        _map_panel(ax, p["m"], resolution, p.get("paths"), p.get("pos"), p.get("theta"), p.get("radius", 0.5),
                   p.get("readings"), p.get("labels"), p.get("max_range"), p.get("title"))
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, dpi)


def _plot_series(ax, x, series: dict, ls="-", colors=PATH_COLORS, start=0) -> list:
    """Plot 1-D series (or 2-D [runs, T]: mean line with ±std band) against ``x``; returns the line handles."""
    handles = []
    for k, (name, y) in enumerate(series.items()):
        y = np.asarray(y, float)
        col = colors[(start + k) % len(colors)]
        mean = y.mean(0) if y.ndim == 2 else y
        xs = np.arange(len(mean)) if x is None else np.asarray(x, float)
        (line,) = ax.plot(xs, mean, ls=ls, color=col, label=name)
        if y.ndim == 2 and y.shape[0] > 1:
            sd = y.std(0)
            ax.fill_between(xs, mean - sd, mean + sd, color=col, alpha=0.2, lw=0)
        handles.append(line)
    return handles


def plot_curves_png(path, x, series: dict, xlabel: str, ylabel: str, title=None, twin: dict | None = None,
                    twin_label: str | None = None, dpi=120):
    """Line plot of ``series`` (name -> [T] or [runs, T]) against ``x``; ``twin`` goes on a dashed second y-axis."""
    fig = _new_fig(7.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    handles = _plot_series(ax, x, series)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if twin:
        ax2 = ax.twinx()
        handles += _plot_series(ax2, x, twin, ls="--", start=len(series))
        ax2.set_ylabel(twin_label or ", ".join(twin))
    ax.legend(handles=handles, labels=[h.get_label() for h in handles], fontsize=8, loc="best")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path, dpi)


def bar_chart_png(path, categories: Sequence[str], series: dict, ylabel: str, title=None,
                  errors: dict | None = None, dpi=120):
    """Grouped bar chart: one group per category, one bar per series (name -> values per category); optional error bars."""
    cats = list(categories)
    n = max(1, len(series))
    width = 0.8 / n
    xs = np.arange(len(cats))
    fig = _new_fig(max(5.0, 1.0 + 0.9 * len(cats) * max(1.0, n / 2)), 4.2)
    ax = fig.add_subplot(1, 1, 1)
    for k, (name, vals) in enumerate(series.items()):
        err = None if errors is None or name not in errors else np.asarray(errors[name], float)
        ax.bar(xs + (k - (n - 1) / 2) * width, np.asarray(vals, float), width, yerr=err, capsize=3 if err is not None else 0,
               label=name, color=PATH_COLORS[k % len(PATH_COLORS)])
    ax.set_xticks(xs)
    ax.set_xticklabels(cats)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    if series:
        ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path, dpi)

