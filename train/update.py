"""The DQN update: n-step Bellman targets from a target network (optionally Double DQN, optionally
advantage learning), Huber loss, Adam with gradient clipping (optax), and the hard target copy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from jaxpong.sharding import Shards


def make_optimizer(learning_rate: float, adam_eps: float, max_grad_norm: float,
                   final_learning_rate: float | None = None, decay_begin: int = 0, decay_updates: int = 0):
    """Adam after global-norm clipping. The learning rate holds at ``learning_rate`` for
    ``decay_begin`` updates, then falls linearly to ``final_learning_rate`` over ``decay_updates``:
    late in a run, smaller steps keep a nearly solved greedy policy from swinging between
    evaluations. The rate is always a schedule (constant when no final rate is given), so the
    optimizer state has one structure whatever the settings."""
    final = learning_rate if final_learning_rate is None else final_learning_rate
    span = max(decay_updates, 1)

    def schedule(count):
        # The hold returns the rate itself, not optax.linear_schedule's (lr - final) * 1 + final,
        # which rounds differently in float32 and, through 1- and 2-device programs that fuse it
        # differently, let their parameters drift apart by up to 1.8e-4 in 64 updates.
        fall = learning_rate + (final - learning_rate) * jnp.clip((count - decay_begin) / span, 0.0, 1.0)
        return jnp.where(count <= decay_begin, learning_rate, fall)

    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(schedule, eps=adam_eps))


def td_targets(returns, discounts, q_next_target, q_next_online=None):
    """``returns + discounts * Q_target(s', a*)``; a* = argmax of the online network's Q(s') for
    Double DQN (``q_next_online`` given), else of the target network's."""
    chooser = q_next_target if q_next_online is None else q_next_online
    best = jnp.argmax(chooser, axis=-1)
    return returns + discounts * jnp.take_along_axis(q_next_target, best[:, None], axis=-1)[:, 0]


def advantage_learning_targets(targets, q_target, actions, alpha: float):
    """``targets - alpha * (max_b Q_target(s, b) - Q_target(s, a))``: Bellemare et al.'s (2016)
    advantage-learning operator. Its fixed point keeps the greedy action's value and lowers every
    other action's by its gap / (1 - alpha), so small errors in Q flip the argmax less often. In
    Pong the gaps are tiny where it matters (about 0.01 against 0.75 a point in the states where
    greedy games of the defaults lock into loops), and there a flip decides a whole game."""
    gap = jnp.max(q_target, axis=-1) - jnp.take_along_axis(q_target, actions[:, None], axis=-1)[:, 0]
    return targets - alpha * gap


def make_loss(apply_fn, double_dqn: bool, huber_delta: float, advantage_learning: float = 0.0):
    """``loss(params, target_params, batch) -> (mean Huber TD loss, mean Q of the actions taken)``;
    ``advantage_learning`` is alpha of ``advantage_learning_targets`` (0: the Bellman targets, and
    the program of a loss without it)."""

    def loss_fn(params, target_params, batch):
        q_next_target = apply_fn(target_params, batch["next_obs"])
        q_next_online = apply_fn(params, batch["next_obs"]) if double_dqn else None
        targets = td_targets(batch["returns"], batch["discounts"], q_next_target, q_next_online)
        if advantage_learning:
            q_target = apply_fn(target_params, batch["obs"])
            targets = advantage_learning_targets(targets, q_target, batch["actions"], advantage_learning)
        targets = jax.lax.stop_gradient(targets)
        q = apply_fn(params, batch["obs"])
        q_taken = jnp.take_along_axis(q, batch["actions"][:, None], axis=-1)[:, 0]
        loss = optax.huber_loss(q_taken, targets, delta=huber_delta).mean()
        return loss, q_taken.mean()

    return loss_fn


def make_update(apply_fn, optimizer, double_dqn: bool, huber_delta: float, shards: Shards = Shards(),
                advantage_learning: float = 0.0):
    """``update(params, target_params, opt_state, batch) -> (params, opt_state, loss, q_taken_mean)``.

    Sharded, every device gets the whole batch, computes the loss on its slice, and the gradients
    (means over equal slices) are averaged across devices: the gradient of the whole batch's mean
    loss, so every device applies the same step to its copy of the parameters.
    """
    loss_fn = make_loss(apply_fn, double_dqn, huber_delta, advantage_learning)

    def update(params, target_params, opt_state, batch):
        batch = jax.tree_util.tree_map(shards.take, batch)
        (loss, q_mean), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, target_params, batch)
        grads, loss, q_mean = shards.mean((grads, loss, q_mean))
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss, q_mean

    return update
