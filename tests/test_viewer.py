import matplotlib.image as mpimg
import numpy as np
import pytest

from jaxnav import viewer
from jaxnav.types import FREE, NUM_RAYS, OBJECT, RAY_SPACING_DEG, WALL, Map

RES = 0.5
H, W = 16, 20


def make_map():
    """20x16 grid (0.5 m cells): a wall box and an object box, boxes in metres matching the grid."""
    grid = np.zeros((H, W), np.int8)
    cells = [((4, 9), (6, 10), WALL), ((10, 14), (12, 17), OBJECT)]  # (rows [i0,i1), cols [j0,j1), label)
    boxes, labels = [], []
    for (i0, i1), (j0, j1), lab in cells:
        grid[i0:i1, j0:j1] = lab
        boxes.append([j0 * RES, i0 * RES, j1 * RES, i1 * RES])
        labels.append(lab)
    return Map(grid=grid, boxes=np.array(boxes, np.float32), box_label=np.array(labels, np.int8),
               box_valid=np.ones(len(boxes), bool), start=np.array([1.0, 1.0], np.float32),
               goal=np.array([8.5, 6.5], np.float32))


def march_rays(m, pos, theta, radius, max_range, step=0.01):
    """Brute-force numpy ray march: readings from the rim and hit labels (outside the grid = wall)."""
    grid = np.asarray(m.grid)
    dists, labs = [], []
    for i in range(NUM_RAYS):
        a = theta + np.deg2rad(RAY_SPACING_DEG * i)
        u = np.array([np.cos(a), np.sin(a)])
        d, lab = max_range, FREE
        for t in np.arange(0.0, max_range, step):
            x, y = pos + (radius + t) * u
            j, k = int(np.floor(x / RES)), int(np.floor(y / RES))
            cell = WALL if not (0 <= j < W and 0 <= k < H) else grid[k, j]
            if cell != FREE:
                d, lab = t, int(cell)
                break
        dists.append(d)
        labs.append(lab)
    return np.array(dists), np.array(labs)


def assert_png(path):
    assert path.exists()
    assert path.read_bytes()[:4] == b"\x89PNG"
    img = mpimg.imread(str(path))
    assert img.ndim == 3 and img.var() > 0


def test_render_png(tmp_path):
    m = make_map()
    pos, theta = np.array([2.5, 3.0]), 0.3
    readings, labels = march_rays(m, pos, theta, 0.5, 4.0)
    assert set(labels.tolist()) >= {WALL}  # the example exercises at least one hit
    path_xy = np.stack([np.linspace(1.0, 8.5, 30), 1.0 + 5.5 * np.linspace(0, 1, 30) ** 2], -1)
    out = viewer.render_png(tmp_path / "sub" / "map.png", m, RES, pos=pos, theta=theta, radius=0.5,
                            readings=readings, labels=labels, max_range=4.0,
                            paths=[path_xy, (path_xy + 0.3, "purple", "shifted")], title="test map")
    assert_png(tmp_path / "sub" / "map.png")
    assert str(out) == str(tmp_path / "sub" / "map.png")


def test_render_png_no_labels_and_jax_arrays(tmp_path):
    jnp = pytest.importorskip("jax.numpy")
    m = make_map()
    jm = Map(*(jnp.asarray(getattr(m, f)) for f in ("grid", "boxes", "box_label", "box_valid", "start", "goal")))
    viewer.render_png(tmp_path / "j.png", jm, RES, pos=jnp.array([2.5, 3.0]), theta=jnp.float32(1.0),
                      readings=jnp.full(9, 2.0), max_range=2.0)
    assert_png(tmp_path / "j.png")


def test_batched_map_rejected(tmp_path):
    m = make_map()
    bm = Map(grid=np.stack([m.grid, m.grid]), boxes=m.boxes, box_label=m.box_label, box_valid=m.box_valid,
             start=m.start, goal=m.goal)
    with pytest.raises(ValueError):
        viewer.render_png(tmp_path / "b.png", bm, RES)


def test_render_grid_png(tmp_path):
    m = make_map()
    xy = np.stack([np.linspace(1.0, 8.5, 20), np.linspace(1.0, 6.5, 20)], -1)
    panels = [dict(m=m, paths=[(xy, "C%d" % k, "agent %d" % k)], title="map %d" % k) for k in range(4)]
    viewer.render_grid_png(tmp_path / "grid.png", panels, RES, ncols=2, title="four maps")
    assert_png(tmp_path / "grid.png")


def test_plot_curves_png(tmp_path):
    x = np.arange(100)
    series = {"Q": np.cumsum(np.random.default_rng(0).normal(size=100)),
              "SARSA (3 seeds)": np.random.default_rng(1).normal(size=(3, 100)).cumsum(1)}
    viewer.plot_curves_png(tmp_path / "curves.png", x, series, "episode", "return", title="learning",
                           twin={"epsilon": np.exp(-x / 30.0)})
    assert_png(tmp_path / "curves.png")


def test_bar_chart_png(tmp_path):
    viewer.bar_chart_png(tmp_path / "bars.png", ["map A", "map B", "map C"],
                         {"success": [0.9, 0.7, 0.5], "collision": [0.05, 0.2, 0.3]}, "rate", title="bars",
                         errors={"success": [0.02, 0.05, 0.04]})
    assert_png(tmp_path / "bars.png")
