"""General ray layouts (EnvParams.num_rays / ray_fov_deg): the thesis layout unchanged, other
layouts consistent with it, and bad values refused."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import sensors


def test_offsets_thesis_and_fov():
    np.testing.assert_allclose(sensors.ray_offsets_deg(), 40.0 * np.arange(9))
    np.testing.assert_allclose(sensors.ray_offsets_deg(200, 360.0)[:3], [0.0, 1.8, 3.6])
    np.testing.assert_allclose(sensors.ray_offsets_deg(5, 90.0), [-45.0, -22.5, 0.0, 22.5, 45.0])
    np.testing.assert_allclose(sensors.ray_offsets_deg(1, 90.0), [0.0])
    d = np.asarray(sensors.ray_directions(jnp.float32(0.3), 9, 360.0))
    np.testing.assert_array_equal(d, np.asarray(sensors.ray_directions(jnp.float32(0.3))))
    for bad in [(0, 360.0), (9, 0.0), (9, 400.0)]:
        with pytest.raises(ValueError, match="num_rays"):
            sensors.ray_offsets_deg(*bad)


def test_layout_readings_agree_and_obs_grows():
    """18 rays over 360° include the thesis's 9 (every other one): same readings and wall flags."""
    env9, p9 = jaxnav.make("small")
    env18, p18 = jaxnav.make("small", num_rays=18)
    key = jax.random.PRNGKey(3)
    obs9, st = env9.reset(key, p9)
    obs18 = env18.observation(key, st, p18)
    assert obs18.shape == (38,) and env18.observation_space(p18).shape == (38,)
    assert jaxnav.env.obs_size(p18) == 38 and jaxnav.env.obs_size(p9) == jaxnav.OBS_SIZE == 20
    np.testing.assert_allclose(np.asarray(obs18[:18:2]), np.asarray(obs9[:9]), atol=1e-5)
    np.testing.assert_array_equal(np.asarray(obs18[18:20]), np.asarray(obs9[9:11]))  # V/8 and I unchanged
    np.testing.assert_array_equal(np.asarray(obs18[20::2]), np.asarray(obs9[11:]))
    # A step keeps the layout (auto-reset cache included).
    o, st2, *_ = jax.jit(env18.step)(key, env18.reset(key, p18)[1], jnp.int32(0), p18)
    assert o.shape == (38,) and st2.reset_obs.shape == (38,)


def test_bad_layout_refused():
    with pytest.raises(ValueError, match="num_rays"):
        jaxnav.make("small", num_rays=0)
    with pytest.raises(ValueError, match="ray_fov_deg"):
        jaxnav.make("small", ray_fov_deg=0.0)
