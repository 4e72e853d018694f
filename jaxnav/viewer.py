"""Headless matplotlib rendering of jaxnav maps, robots, paths and learning curves (Jumanji viewer style).

Every function takes ONE map / robot (numpy or jax arrays, converted with ``np.asarray``); index a
batch first (``jax.tree.map(lambda a: a[i], batched_map)``); ``animate`` takes a recording of K
episodes (``evaluation.record_heldout``). Figures are built with ``matplotlib.figure.Figure`` +
``FigureCanvasAgg``, never pyplot, so this is thread-safe and needs no display. Paths differ in line
style and marker as well as colour, and legends sit outside the map, so the figures read in
grey-scale and no legend covers a start or a goal.
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from typing import Iterator, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from jaxnav.types import FREE, OBJECT, PROPERTY_NAMES, RAY_OFFSETS_DEG, WALL, Map

CELL_COLORS = {FREE: "#ffffff", WALL: "#404040", OBJECT: "#c0702a"}  # free white, wall dark grey, object orange-brown
RAY_COLORS = {WALL: "#1f4fd0", OBJECT: "#e07000", FREE: "#9a9a9a"}  # hit wall / hit object / nothing in range
RAY_MARKERS = {WALL: "x", OBJECT: "o"}  # hit markers: the labels differ in shape too (grey-scale)
PATH_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
PATH_STYLES = ("-", "--", "-.", ":")  # the k-th unstyled path's line style: paths differ in grey-scale too
# Fig. 5.2's paths: colours of distinct lightness plus distinct line styles and markers.
OPTIMAL_STYLE = dict(color="#1a9850", ls="-", lw=2.8)
GREEDY_STYLE = dict(color="#08306b", ls="--", lw=1.8)
RUNS_STYLE = dict(color="#f28e2b", ls="-.", lw=1.6, marker="o", markersize=3, markevery=10)
BELIEF_COLORS = ("#f7f7f7", "#a6a6a6", "#1a1a1a")  # believed free / unknown / occupied: light, mid, dark grey
WAYPOINT_COLOR = "#c51b7d"
_CMAP = ListedColormap([CELL_COLORS[FREE], CELL_COLORS[WALL], CELL_COLORS[OBJECT]])
_BELIEF_CMAP = ListedColormap(list(BELIEF_COLORS))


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
                ax.plot(*b, marker=RAY_MARKERS.get(int(lab), "x"), color=col, markersize=5, mfc="none", zorder=6)
    ax.add_patch(Circle(tuple(pos), radius, facecolor="#8ecae6", edgecolor="#023047", lw=1.5, zorder=7))
    tip = pos + radius * np.array([math.cos(theta), math.sin(theta)])
    ax.plot([pos[0], tip[0]], [pos[1], tip[1]], color="#023047", lw=2, zorder=8)


def draw_path(ax, xy, color, label=None, **style) -> None:
    """Draw a trajectory [T, 2] (metres) as a line with a dot at its end; ``style``: more
    ``Axes.plot`` options (``ls``, ``lw``, ``marker``, ...)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    ax.plot(xy[:, 0], xy[:, 1], **dict(dict(color=color, lw=1.8, label=label, zorder=4), **style))
    if len(xy):
        ax.plot(*xy[-1], marker=".", color=style.get("color", color), markersize=8, zorder=4)


def _draw_paths(ax, paths) -> bool:
    """Draw a list of [T,2] arrays or (array[, color[, label[, style dict]]]) tuples (an unstyled
    k-th path gets ``PATH_STYLES[k]``); True if any has a label."""
    any_label = False
    for k, p in enumerate(paths or ()):
        xy, color, label, style = (tuple(p) + (None, None, None))[:4] if isinstance(p, tuple) else (p, None, None, None)
        style = dict(style or {"ls": PATH_STYLES[k % len(PATH_STYLES)]})
        draw_path(ax, xy, color or style.pop("color", None) or PATH_COLORS[k % len(PATH_COLORS)], label, **style)
        any_label |= label is not None
    return any_label


def _map_panel(ax, m, resolution, paths=None, pos=None, theta=None, radius=0.5, readings=None, labels=None,
               max_range=None, title=None) -> None:
    """Map + paths + optional robot on one axes."""
    draw_map(ax, m, resolution)
    has_legend = _draw_paths(ax, paths)
    if pos is not None:
        draw_robot(ax, pos, 0.0 if theta is None else theta, radius, readings, max_range, labels)
    if has_legend:  # below the axes: inside it would cover the start or the goal on some map
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize=7, ncol=1, frameon=False)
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


CURVE_MARKERS = ("", "o", "s", "^", "D", "v")  # the 5th.. series add markers to the 4 line styles
BAR_HATCHES = ("", "//", "..", "xx", "\\\\", "--")  # bars of different series differ in hatching too


def _plot_series(ax, x, series: dict, ls=None, colors=PATH_COLORS, start=0) -> list:
    """Plot 1-D series (or 2-D [runs, T]: mean line with ±std band) against ``x``; returns the line handles.
    Series differ in line style (``ls=None``: ``PATH_STYLES`` in turn, then markers too) as well as colour."""
    handles = []
    for k, (name, y) in enumerate(series.items()):
        y = np.asarray(y, float)
        col = colors[(start + k) % len(colors)]
        mean = y.mean(0) if y.ndim == 2 else y
        xs = np.arange(len(mean)) if x is None else np.asarray(x, float)
        i = start + k
        style = dict(ls=ls or PATH_STYLES[i % len(PATH_STYLES)], marker=CURVE_MARKERS[(i // len(PATH_STYLES)) % len(CURVE_MARKERS)],
                     markevery=max(1, len(mean) // 12), markersize=4)
        (line,) = ax.plot(xs, mean, color=col, label=name, **style)
        if y.ndim == 2 and y.shape[0] > 1:
            sd = y.std(0)
            ax.fill_between(xs, mean - sd, mean + sd, color=col, alpha=0.2, lw=0)
        handles.append(line)
    return handles


def plot_curves_png(path, x, series: dict, xlabel: str, ylabel: str, title=None, twin: dict | None = None,
                    twin_label: str | None = None, dpi=120):
    """Line plot of ``series`` (name -> [T] or [runs, T]) against ``x``; ``twin`` goes on a second y-axis
    (its lines take the next line styles); the legend sits below the axes."""
    fig = _new_fig(7.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    handles = _plot_series(ax, x, series)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if twin:
        ax2 = ax.twinx()
        handles += _plot_series(ax2, x, twin, start=len(series))
        ax2.set_ylabel(twin_label or ", ".join(twin))
    # Below the axes: "best" inside would weigh only the first axes' lines, not the twin's.
    ax.legend(handles=handles, labels=[h.get_label() for h in handles], fontsize=8, loc="upper center",
              bbox_to_anchor=(0.5, -0.16), ncol=min(3, len(handles)), frameon=False)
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
               label=name, color=PATH_COLORS[k % len(PATH_COLORS)], hatch=BAR_HATCHES[k % len(BAR_HATCHES)],
               edgecolor="white")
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



# ---------------------------------------------------------------------------------------------
# Animated episodes (eval.py --animate)
# ---------------------------------------------------------------------------------------------
OUTCOMES = ("success", "collision", "timeout")


def frame_count(steps, stride: int) -> int:
    """Frames of an animation of episodes of ``steps`` [K] steps: steps 0, stride, 2 stride, ... up to
    the longest episode's end, which is always shown: ``ceil(max(steps) / stride) + 1``."""
    return -(-max(1, int(np.max(steps))) // int(stride)) + 1


def _ray_segments(pos, theta, readings, offsets_deg, radius):
    """Rays [n, 2, 2] from the rim to the reading and their end points [n, 2]."""
    u = np.stack([np.cos(theta + np.deg2rad(offsets_deg)), np.sin(theta + np.deg2rad(offsets_deg))], -1)
    a, b = pos + radius * u, pos + (radius + readings)[:, None] * u
    return np.stack([a, b], 1), b


def animation_frames(rec: dict, title: str | None = None, titles: Sequence[str] | None = None,
                     dpi: int = 80, panel_in: float = 3.0) -> Iterator[np.ndarray]:
    """The RGB frames (uint8 [h, w, 3]) of the K recorded episodes of ``rec``
    (``evaluation.record_heldout``), side by side: the map with the path so far, the robot disc and
    heading, its rays coloured (and marked) by hit label, start, goal, the step counter and p_t; for
    a belief env a second row beneath with the robot's belief (free / unknown / occupied) and its
    waypoint. Frame j shows step min(j·stride, episode length) of each episode (``frame_count``).
    One figure is built and its artists updated per frame (no per-frame jit or figure)."""
    maps, stride = rec["maps"], int(rec["stride"])
    pos_all, theta_all = np.asarray(rec["pos"], float), np.asarray(rec["theta"], float)
    steps = np.asarray(rec["steps"]).astype(int)
    k_eps = pos_all.shape[0]
    radius = float(rec["radius"])
    offsets = np.asarray(rec.get("ray_offsets_deg", RAY_OFFSETS_DEG), float)
    belief = rec.get("belief")
    waypoint = rec.get("waypoint")
    grids = np.asarray(maps.grid)
    h, w = grids.shape[-2:]
    res = float(rec.get("resolution", 1.0))
    ext = (0.0, w * res, 0.0, h * res)
    rows = 2 if belief is not None else 1
    legend_in, title_in = 0.55, (0.45 if title else 0.15)
    fig = _new_fig(panel_in * k_eps, panel_in * rows + legend_in + title_in)
    fig.set_dpi(dpi)
    fig_h = panel_in * rows + legend_in + title_in
    fig.subplots_adjust(left=0.01, right=0.99, wspace=0.06, hspace=0.16, bottom=legend_in / fig_h,
                        top=1.0 - title_in / fig_h)
    outcome = np.where(rec["success"], 0, np.where(rec["collision"], 1, 2))
    panels = []
    for k in range(k_eps):
        m = Map(grid=grids[k], boxes=None, box_label=None, box_valid=None, start=np.asarray(maps.start)[k],
                goal=np.asarray(maps.goal)[k])
        axes = [fig.add_subplot(rows, k_eps, k + 1)]
        if rows == 2:
            axes.append(fig.add_subplot(rows, k_eps, k_eps + k + 1))
        draw_map(axes[0], m, res)
        axes[0].set_title(titles[k] if titles else f"episode {k}", fontsize=8, pad=2)
        p = {"path": [], "robot": [], "heading": []}
        if rows == 2:
            ax = axes[1]
            p["belief"] = ax.imshow(np.ones((h, w), np.int8), cmap=_BELIEF_CMAP, vmin=-0.5, vmax=2.5, origin="lower",
                                    extent=ext, interpolation="nearest")
            ax.set_xlim(ext[0], ext[1])
            ax.set_ylim(ext[2], ext[3])
            ax.set_aspect("equal")
            ax.plot(*m.start, marker="^", color="red", markersize=7, markeredgecolor="k", ls="none", zorder=5)
            ax.plot(*m.goal, marker="o", color="limegreen", markersize=7, markeredgecolor="k", ls="none", zorder=5)
            ax.set_title("its belief" if waypoint is None else "its belief and waypoint", fontsize=8, pad=2)
            if waypoint is not None:
                (p["wp_line"],) = ax.plot([], [], color=WAYPOINT_COLOR, lw=1.0, ls=":", zorder=6)
                (p["wp"],) = ax.plot([], [], marker="*", color=WAYPOINT_COLOR, markersize=10, markeredgecolor="k",
                                     ls="none", zorder=9)
        for ax in axes:
            ax.set_xticks([])
            ax.set_yticks([])
            (line,) = ax.plot([], [], color=PATH_COLORS[0], lw=1.4, zorder=4)
            disc = ax.add_patch(Circle((0.0, 0.0), radius, facecolor="#8ecae6", edgecolor="#023047", lw=1.2, zorder=7))
            (head,) = ax.plot([], [], color="#023047", lw=1.6, zorder=8)
            p["path"].append(line)
            p["robot"].append(disc)
            p["heading"].append(head)
        p["rays"] = axes[0].add_collection(LineCollection([], lw=1.0, zorder=6))
        p["hits"] = {lab: axes[0].plot([], [], ls="none", marker=RAY_MARKERS[lab], color=RAY_COLORS[lab], mfc="none",
                                       markersize=4, zorder=6)[0] for lab in (WALL, OBJECT)}
        p["text"] = axes[0].text(0.02, 0.98, "", transform=axes[0].transAxes, va="top", ha="left", fontsize=7,
                                 zorder=10, bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.5", alpha=0.85))
        panels.append(p)
    handles = [Line2D([], [], color=PATH_COLORS[0], lw=1.4, label="path"),
               Line2D([], [], color=RAY_COLORS[WALL], marker="x", label="ray: wall hit"),
               Line2D([], [], color=RAY_COLORS[OBJECT], marker="o", mfc="none", label="ray: object hit"),
               Line2D([], [], color=RAY_COLORS[FREE], ls="--", label="ray: nothing in range"),
               Line2D([], [], marker="^", color="red", markeredgecolor="k", ls="none", label="start"),
               Line2D([], [], marker="o", color="limegreen", markeredgecolor="k", ls="none", label="goal")]
    if belief is not None:
        handles += [Patch(fc=c, ec="0.4", label=f"believed {n}") for c, n in zip(BELIEF_COLORS, ("free", "unknown", "occupied"))]
        if waypoint is not None:
            handles.append(Line2D([], [], marker="*", color=WAYPOINT_COLOR, markeredgecolor="k", ls="none",
                                  label="waypoint"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), max(3, 2 * k_eps)), fontsize=7,
               frameon=False, bbox_to_anchor=(0.5, 0.0))
    if title:
        fig.suptitle(title, fontsize=9)
    canvas = fig.canvas
    n_frames = frame_count(steps, stride)
    for j in range(n_frames):
        for k, p in enumerate(panels):
            t = min(j * stride, steps[k])
            pos, theta = pos_all[k, t], theta_all[k, t]
            tip = pos + radius * np.array([math.cos(theta), math.sin(theta)])
            for line, disc, head in zip(p["path"], p["robot"], p["heading"]):
                line.set_data(pos_all[k, :t + 1, 0], pos_all[k, :t + 1, 1])
                disc.set_center(tuple(pos))
                head.set_data([pos[0], tip[0]], [pos[1], tip[1]])
            labels = np.asarray(rec["labels"][k, t]).astype(int)
            segs, ends = _ray_segments(pos, theta, np.asarray(rec["readings"][k, t], float), offsets, radius)
            p["rays"].set_segments(list(segs))
            p["rays"].set_colors([RAY_COLORS.get(int(lab), RAY_COLORS[WALL]) for lab in labels])
            p["rays"].set_linestyles(["-" if lab else "--" for lab in labels])
            for lab, mk in p["hits"].items():
                mk.set_data(ends[labels == lab, 0], ends[labels == lab, 1])
            prop = PROPERTY_NAMES[int(rec["prop"][k, t])]
            end = f": {OUTCOMES[outcome[k]]}" if t == steps[k] else ""
            p["text"].set_text(f"step {t}/{rec.get('max_steps', '?')}  {prop}{end}")
            if belief is not None:
                p["belief"].set_data(np.asarray(belief[k, min(j, belief.shape[1] - 1)]) + 1)
                if waypoint is not None:
                    wp = np.asarray(waypoint[k, t], float)
                    p["wp"].set_data([wp[0]], [wp[1]])
                    p["wp_line"].set_data([pos[0], wp[0]], [pos[1], wp[1]])
        canvas.draw()
        yield np.asarray(canvas.buffer_rgba())[..., :3].copy()


def animate(path, rec: dict, title: str | None = None, titles: Sequence[str] | None = None, fps: float = 10.0,
            dpi: int = 80, mp4: bool | None = None, hold_last_s: float = 1.5) -> list:
    """Write the K recorded episodes of ``rec`` (``evaluation.record_heldout``) as an animated GIF at
    ``path`` (``animation_frames``: ``frame_count(rec["steps"], rec["stride"])`` frames at ``fps``,
    the last held ``hold_last_s``) and, when ``mp4`` (default: when ``ffmpeg`` is on PATH; without it
    the MP4 is skipped), an MP4 beside it. Frames share one palette (the first frame's, which holds
    the legend and so every colour drawn). Returns the written paths."""
    from PIL import Image

    if fps <= 0:
        raise ValueError(f"fps={fps}: allowed values are numbers > 0")
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    ffmpeg = shutil.which("ffmpeg")
    if mp4 is None:
        mp4 = ffmpeg is not None
    if mp4 and ffmpeg is None:
        raise ValueError("mp4=True: no ffmpeg on PATH (install ffmpeg, or pass mp4=None / False)")
    mp4_path = os.path.splitext(path)[0] + ".mp4"
    proc, palette, frames = None, None, []
    for rgb in animation_frames(rec, title, titles, dpi):
        img = Image.fromarray(rgb)
        if palette is None:
            palette = img.quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
            if mp4:
                hh, ww = rgb.shape[:2]
                proc = subprocess.Popen(
                    [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{ww}x{hh}",
                     "-r", str(fps), "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
                     "-c:v", "libx264", mp4_path], stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        frames.append(img.quantize(palette=palette, dither=Image.Dither.NONE))
        if proc is not None:
            proc.stdin.write(rgb.tobytes())
    ms = max(20, int(round(1000.0 / fps / 10.0)) * 10)  # GIF delays are centiseconds
    durations = [ms] * (len(frames) - 1) + [max(ms, int(round(hold_last_s * 1000)))]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=durations, loop=0, disposal=1)
    out = [path]
    if proc is not None:
        _, err = proc.communicate()
        if proc.returncode == 0:
            out.append(mp4_path)
        else:
            print(f"warning: ffmpeg failed (exit {proc.returncode}); no MP4 written: "
                  f"{err.decode(errors='replace').strip()[-300:]}", file=sys.stderr)
    return out
