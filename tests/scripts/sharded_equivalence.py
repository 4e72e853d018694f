"""Run by tests/test_sharding.py in a subprocess with 4 fake CPU devices (XLA_FLAGS set there).

Trains the same tiny NNQL run on 4 devices and on 1, checks the parameters agree, then restores
each run's checkpoint on the other device count and continues it. Prints one JSON line.
"""
import json
import sys
from pathlib import Path

import jax
import numpy as np

from jaxnav.run import checkpoint, trainer

out = Path(sys.argv[1])
cfg = dict(env="small", n_envs=8, num_updates=20, batch_size=32, replay_capacity=1024, learning_starts=16,
           maps_refresh_every=10)
assert len(jax.devices()) == 4, jax.devices()


def flat(tree):
    return np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree.leaves(tree)])


res = {}
states = {}
for n in (4, 1):
    rs, algo = trainer.train(out / f"d{n}", "nnql", cfg, seed=3, chunk=10, progress=False, plots=False, devices=n,
                             stop_after=10)
    states[n] = rs
    res[f"obs_sharding_{n}"] = list(rs.obs.sharding.spec) if n > 1 else "single"
p4, p1 = flat(states[4].params), flat(states[1].params)
res["params_max_abs_diff"] = float(np.abs(p4 - p1).max())
res["obs_max_abs_diff"] = float(np.abs(np.asarray(states[4].obs) - np.asarray(states[1].obs)).max())
# Cross restore: the 4-device checkpoint continues on 1 device and the 1-device one on 4.
for saved, resumed in ((4, 1), (1, 4)):
    rs, _ = trainer.train(out / f"d{saved}", "nnql", cfg, seed=3, resume=True, progress=False, plots=False,
                          devices=resumed)
    res[f"final_{saved}to{resumed}"] = flat(rs.params).tolist()
    res[f"devices_{saved}to{resumed}"] = len(rs.obs.sharding.device_set)
a, b = np.array(res.pop("final_4to1")), np.array(res.pop("final_1to4"))
res["cross_restore_max_abs_diff"] = float(np.abs(a - b).max())
try:
    trainer.train(out / "bad", "nnql", dict(cfg, n_envs=6), seed=0, progress=False, plots=False, devices=4)
    res["indivisible_error"] = None
except ValueError as e:
    res["indivisible_error"] = str(e)
print(json.dumps(res))
