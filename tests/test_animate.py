"""Watching episodes (issue 21): ``evaluation.record_heldout`` records K episodes in one jitted
rollout, ``viewer.animate`` writes them as an animated GIF (MP4 only with ffmpeg)."""
import shutil

import jax
import numpy as np
import pytest
from PIL import Image

import jaxnav
from jaxnav import belief as bl
from jaxnav import evaluation, viewer
from jaxnav.types import FREE, OBJECT, WALL, Map

MAX_STEPS = 24
STRIDE = 5


def synthetic(steps=(7, 12), stride=STRIDE, with_belief=True):
    """A recording by hand (no jit): K = 2 robots driving diagonally on empty 16 x 16 maps."""
    k, s = len(steps), stride * -(-max(steps) // stride)
    grid = np.zeros((k, 16, 16), np.int8)
    grid[:, 8, 4:9] = WALL
    grid[:, 3, 11:13] = OBJECT
    t = np.minimum(np.arange(s + 1)[None, :], np.asarray(steps)[:, None])  # frozen after the episode
    pos = np.stack([1.5 + 0.8 * t, 1.5 + 0.6 * t], -1).astype(np.float32)
    labels = np.tile(np.array([WALL, OBJECT, FREE] * 3, np.int8), (k, s + 1, 1))
    rec = dict(maps=Map(grid=grid, boxes=None, box_label=None, box_valid=None, start=pos[:, 0], goal=pos[:, -1]),
               pos=pos, theta=np.full((k, s + 1), 0.6, np.float32), readings=np.where(labels == FREE, 4.0, 1.5),
               labels=labels, prop=np.ones((k, s + 1), np.int8), steps=np.asarray(steps),
               success=np.array([True] * k), collision=np.zeros(k, bool), timeout=np.zeros(k, bool),
               stride=stride, max_steps=s, ray_offsets_deg=np.arange(9) * 40.0, radius=0.5, max_range=4.0,
               resolution=1.0)
    if with_belief:
        rec["belief"] = np.random.default_rng(0).integers(-1, 2, (k, s // stride + 1, 16, 16)).astype(np.int8)
        rec["waypoint"] = pos + 1.0
    return rec


def test_frame_count():
    assert viewer.frame_count([7, 12], 5) == 4  # steps 0, 5, 10, 12
    assert viewer.frame_count([10], 5) == 3  # 0, 5, 10
    assert viewer.frame_count([3, 1], 1) == 4


def test_animate_writes_a_gif_with_the_expected_frames(tmp_path, monkeypatch):
    monkeypatch.setattr(viewer.shutil, "which", lambda name: None)  # no ffmpeg: the MP4 is skipped silently
    rec = synthetic()
    out = viewer.animate(tmp_path / "sub" / "ep.gif", rec, title="run, step 0, test", titles=["a", "b"], fps=5)
    assert out == [str(tmp_path / "sub" / "ep.gif")] and not (tmp_path / "sub" / "ep.mp4").exists()
    with Image.open(out[0]) as im:
        assert im.format == "GIF" and im.n_frames == viewer.frame_count(rec["steps"], STRIDE) == 4
        assert im.info.get("loop") == 0
        w, h = im.size
    with Image.open(viewer.animate(tmp_path / "plain.gif", synthetic(with_belief=False))[0]) as im:
        assert im.n_frames == 4 and im.size[0] == w and im.size[1] < h  # no belief row beneath
    with pytest.raises(ValueError, match="ffmpeg"):
        viewer.animate(tmp_path / "x.gif", rec, mp4=True)
    with pytest.raises(ValueError, match="fps=0"):
        viewer.animate(tmp_path / "x.gif", rec, fps=0)


def test_animate_writes_an_mp4_with_ffmpeg(tmp_path):
    if shutil.which("ffmpeg") is None:
        pytest.skip("no ffmpeg on PATH: animate skips the MP4 (the GIF tests cover the frames)")
    out = viewer.animate(tmp_path / "ep.gif", synthetic(), fps=10)
    assert out == [str(tmp_path / "ep.gif"), str(tmp_path / "ep.mp4")] and (tmp_path / "ep.mp4").stat().st_size > 1000


def test_record_heldout_equals_rollout_and_animates(tmp_path):
    """The recording is the evaluation's rollout (same steps, same keys): its positions equal
    ``rollout``'s trajectory; per-step arrays hold S + 1 entries (S = stride x ceil(max_steps / stride))."""
    env, params = jaxnav.make("small", max_steps=MAX_STEPS)
    policy = lambda obs, st: jax.vmap(env.safe_action)(st)  # noqa: E731  (the goal-seeking rule)
    keys = evaluation.heldout_keys(3, 2)
    rec = evaluation.record_heldout(env, params, policy, keys, STRIDE)
    s = STRIDE * -(-MAX_STEPS // STRIDE)
    assert rec["pos"].shape == (2, s + 1, 2) and rec["labels"].shape == (2, s + 1, 9) and "belief" not in rec

    def run(k):
        obs, st = jax.vmap(env.reset, in_axes=(0, None))(k, params)
        return evaluation.rollout(env, params, policy, obs, st, jax.random.fold_in(k[0], 1), MAX_STEPS, record=2)

    out, traj = jax.jit(run)(keys)
    np.testing.assert_array_equal(rec["steps"], np.asarray(out["steps"]))
    np.testing.assert_array_equal(rec["success"], np.asarray(out["success"]))
    np.testing.assert_array_equal(rec["pos"][:, :MAX_STEPS + 1], np.asarray(traj))
    for i, n in enumerate(rec["steps"]):
        assert np.all(rec["pos"][i, n:] == rec["pos"][i, n])  # frozen after the episode
        hit = rec["readings"][i] < params.max_range
        assert np.all((rec["labels"][i] != FREE) == hit)
    with Image.open(viewer.animate(tmp_path / "ep.gif", rec, mp4=False)[0]) as im:
        assert im.n_frames == viewer.frame_count(rec["steps"], STRIDE)


def test_record_heldout_belief_snapshots():
    """A belief env also records its belief every ``stride`` steps (-1 free, 0 unknown, +1 occupied)
    and the waypoint; the robot's own cells are believed free."""
    env, params = jaxnav.make("small", max_steps=12)
    benv = bl.BeliefEnv(env, params=params)
    policy = lambda obs, st: jax.vmap(benv.safe_action)(st)  # noqa: E731
    rec = evaluation.record_heldout(benv, params, policy, evaluation.heldout_keys(0, 2), 4)
    assert rec["belief"].shape == (2, 12 // 4 + 1, 32, 32) and rec["belief"].dtype == np.int8
    assert set(np.unique(rec["belief"])) <= {-1, 0, 1}
    assert rec["waypoint"].shape == (2, 13, 2) and np.all(np.isfinite(rec["waypoint"]))
    for i in range(2):
        j = (int(rec["steps"][i]) - 1) // 4  # a snapshot before the episode's last step
        c = np.floor(rec["pos"][i, 4 * j] / params.resolution).astype(int)
        assert rec["belief"][i, j, c[1], c[0]] == -1  # where the robot stands is free
        assert (rec["belief"][i, 0] != 0).any()  # the first rays are folded in at the start
