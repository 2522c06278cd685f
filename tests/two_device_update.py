"""Run by tests/test_distributed.py in a subprocess with 2 forced CPU devices: the trainer's update
(its network, make_update, Adam) from the same parameters on the same batches, unsharded and split
across 2 devices. Prints JSON: per update, the loss of each, and the largest difference of the
gradients (relative to their largest entry) and of the parameters after the update, and how far
the update moved the parameters."""

import json
import os
import sys

os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

from jaxpong.sharding import Shards  # noqa: E402
from train.config import Config  # noqa: E402
from train.network import NatureQNetwork  # noqa: E402
from train.update import make_loss, make_optimizer, make_update  # noqa: E402


def batches(count: int, size: int, actions: int):
    rng = np.random.default_rng(3)
    for _ in range(count):
        yield {
            "obs": rng.integers(0, 256, (size, 4, 84, 84), dtype=np.uint8),
            "next_obs": rng.integers(0, 256, (size, 4, 84, 84), dtype=np.uint8),
            "actions": rng.integers(0, actions, size, dtype=np.int32),
            "returns": rng.normal(0.0, 0.5, size).astype(np.float32),
            "discounts": np.where(rng.random(size) < 0.1, 0.0, 0.99**3).astype(np.float32),
        }


def main(updates: int) -> None:
    config = Config()
    network = NatureQNetwork(num_actions=3)
    optimizer = make_optimizer(config.learning_rate, config.adam_eps, config.max_grad_norm)
    mesh = jax.sharding.Mesh(jax.devices()[:2], ("data",))

    def build(shards):
        update = make_update(network.apply, optimizer, config.double_dqn, config.huber_delta, shards)
        loss_of = make_loss(network.apply, config.double_dqn, config.huber_delta)

        def step(params, target, opt_state, batch):
            # The gradient of the loss on this device's slice, averaged across devices as make_update
            # averages it (Shards.take, Shards.mean): a check of the slicing and the mean themselves.
            # Whether make_update applies that average is what the parameters after it show.
            grads = jax.grad(lambda p: loss_of(p, target, jax.tree_util.tree_map(shards.take, batch))[0])(params)
            params, opt_state, loss, _ = update(params, target, opt_state, batch)
            return params, opt_state, loss, shards.mean(grads)

        return step

    one = jax.jit(build(Shards()))
    two = jax.jit(jax.shard_map(build(Shards("data", 2)), mesh=mesh, in_specs=P(), out_specs=P(), check_vma=False))
    params = network.init(jax.random.PRNGKey(0), jnp.zeros((1, 4, 84, 84), jnp.uint8))
    # A target network apart from the online one, as after training has run a while.
    target = network.init(jax.random.PRNGKey(1), jnp.zeros((1, 4, 84, 84), jnp.uint8))
    state1 = state2 = (params, optimizer.init(params))
    report = []
    for batch in batches(updates, config.batch_size, 3):
        p1, o1, loss1, g1 = one(state1[0], target, state1[1], batch)
        p2, o2, loss2, g2 = two(state2[0], target, state2[1], batch)
        g1, g2, q1, q2, before = jax.device_get((g1, g2, p1, p2, state1[0]))
        report.append({
            "loss_one": float(loss1), "loss_two": float(loss2),
            "grad_rel": max(float(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-30))
                            for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2))),
            "param_diff": max(float(np.max(np.abs(a - b))) for a, b in zip(jax.tree.leaves(q1), jax.tree.leaves(q2))),
            # How far the 1-device update moved a parameter (Adam: about the learning rate).
            "param_step": max(float(np.max(np.abs(a - b))) for a, b in zip(jax.tree.leaves(q1), jax.tree.leaves(before))),
        })
        # Both go on from the 1-device result: each update is compared from the same state.
        state1, state2 = (p1, o1), (p1, o1)
    print(json.dumps(report))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 4)
