"""Early training of the trainer against the same trainer with its network before ShiftConv
(PatchConv layers): same seed, 8 envs, learning from agent step 2,000, 8 chunks of 1,024 agent
steps. Per chunk: whether the episodes ended at the same steps with the same scores, and the
largest relative difference of the finished episodes' mean loss and mean Q.

    PYTHONPATH=. python benchmarks/network_change_metrics.py
"""
import functools

import jax
import numpy as np

import train.loop as L
from train.config import Config
from train.network import NatureQNetwork, PatchConv
cfg = Config(num_envs=8, chunk_steps=128, buffer_size=20_000, learning_starts=2_000, eval_every=0, gif_frames=0, devices=1, probe_states=8)
def run(old):
    orig = L.NatureQNetwork
    if old:
        L.NatureQNetwork = functools.partial(NatureQNetwork, convs=(PatchConv,) * 3)
    try:
        tr = L.make_train(cfg)
    finally:
        L.NatureQNetwork = orig
    s = tr.init(jax.random.PRNGKey(0))
    outs = []
    for _ in range(8):
        s, o = tr.run_chunk(s)
        outs.append(jax.device_get(o))
    return outs, jax.device_get(s)
new, sn = run(False)
old, so = run(True)
for c, (a, b) in enumerate(zip(new, old)):
    same_done = np.array_equal(a["done"], b["done"])
    d = a["done"]
    loss = np.nanmax(np.abs(a["loss"][d] - b["loss"][d]) / np.maximum(np.abs(b["loss"][d]), 1e-6)) if d.any() and np.isfinite(b["loss"][d]).any() else float("nan")
    same_actions_scores = np.array_equal(a["score"][d], b["score"][d])
    mq = np.max(np.abs(a["mean_q"][d] - b["mean_q"][d]) / np.maximum(np.abs(b["mean_q"][d]), 1e-6)) if d.any() else float("nan")
    print(f"chunk {c}: agent steps {(c+1)*128*8}, episodes {int(d.sum())}, same episode ends {same_done}, same scores {same_actions_scores}, loss rel diff {loss:.2e}, mean_q rel diff {mq:.2e}")
pd = max(float(np.max(np.abs(x - y))) for x, y in zip(jax.tree.leaves(sn.params), jax.tree.leaves(so.params)))
print("updates", int(sn.updates), "max param diff after", pd)
