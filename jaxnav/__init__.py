"""jaxnav: end-to-end vectorized robot navigation in JAX (SPEC.md).

``env, params = jaxnav.make("thesis-250")`` gives a gymnax-style env whose state holds its
map, so ``jax.vmap`` over keys runs thousands of robots on thousands of maps.
"""
from jaxnav.env import OBS_SIZE, NavEnv
from jaxnav.registry import BACKENDS, PROFILES, make
from jaxnav.types import (ACTION_NAMES, CS, DS, FS, NUM_ACTIONS, NUM_RAYS, OBJECT, SS, WALL, WS, Discs,
                          EnvParams, EnvState, Map)

__version__ = "0.1.0"
__all__ = ["make", "PROFILES", "NavEnv", "EnvParams", "EnvState", "Map", "Discs", "OBS_SIZE", "ACTION_NAMES",
           "NUM_ACTIONS", "NUM_RAYS", "SS", "CS", "DS", "WS", "FS", "WALL", "OBJECT"]
