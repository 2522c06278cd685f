"""Greedy play of a trained network on jaxpong: scores of whole episodes, and frames for a GIF."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxpong import render
from jaxpong.core import reset_from_table
from jaxpong.vector import VectorEnv


def make_player(env, env_params, network, episodes: int, epsilon: float = 0.0, max_steps: int = 27_000,
                chunk: int = 1_000):
    """``play(params, seed) -> (scores, finished, truncated)``: raw scores (agent - opponent) of
    ``episodes`` games played in parallel, epsilon-greedy, at most ``max_steps`` agent steps each;
    ``truncated`` marks games the env's frame limit ended before either side reached 21 (a greedy
    agent in deterministic Pong can fall into a rally that repeats until then); a game not
    ``finished`` within ``max_steps`` scores what it has so far.

    The parameters and epsilon are arguments of the jitted chunk, so a trainer evaluating every so
    often, or an evaluation at several epsilons (``play(params, seed, epsilon)``), compiles it once; the host checks between chunks whether every game has ended. A chunk is no
    longer than the env's frame cap lets a game last (``episode_step_limit``): every game has ended
    by then, and the scores do not depend on the chunk length.
    """
    limit = env.episode_step_limit(env_params)
    if limit is not None:
        chunk = min(chunk, limit)
    venv = VectorEnv(env, episodes)

    @jax.jit
    def run(params, carry, epsilon):
        def body(c, _):
            obs, state, key, scores, finished, cut = c
            key, k_eps, k_rand, k_env = jax.random.split(key, 4)
            greedy = jnp.argmax(network.apply(params, obs), axis=-1)
            explore = jax.random.uniform(k_eps, (episodes,)) < epsilon
            actions = jnp.where(explore, jax.random.randint(k_rand, (episodes,), 0, env.num_actions), greedy)
            obs, state, _, terminated, truncated, info = venv.transition(k_env, state, actions, env_params)
            ended = info["done"] & ~finished
            scores = jnp.where(ended, info["episode"]["raw_return"], scores)
            cut = jnp.where(ended, truncated & ~terminated, cut)
            return (obs, state, key, scores, finished | info["done"], cut), None

        return jax.lax.scan(body, carry, None, length=chunk)[0]

    # The reset table from the env's own program, the one a trainer's init runs (``VectorEnv.reset_table``),
    # computed at the first game and kept: a trainer plays every evaluation from it.
    start = jax.jit(lambda key, table: venv.initial(key, env_params, table))
    reset_table = functools.cache(lambda: venv.reset_table(env_params))

    default_epsilon = epsilon

    def play(params, seed: int, epsilon: float | None = None):
        epsilon = jnp.float32(default_epsilon if epsilon is None else epsilon)
        # Committed to this process's first device, as a trainer's evaluation passes them: numpy
        # parameters (train.evaluate's, from a checkpoint) would lower to another program, which a
        # persistent compilation cache could not share with the training run's.
        params = jax.device_put(params, jax.local_devices()[0])
        key = jax.random.PRNGKey(seed)
        key, k0 = jax.random.split(key)
        obs, state = start(k0, reset_table())
        carry = (obs, state, key, jnp.zeros(episodes, jnp.float32), jnp.zeros(episodes, bool), jnp.zeros(episodes, bool))
        for _ in range(0, max_steps, chunk):
            carry = run(params, carry, epsilon)
            if bool(carry[4].all()):
                break
        scores, finished, cut = (np.asarray(x) for x in carry[3:6])
        # A game still running keeps the score it has so far (an endless rally adds nothing to it).
        scores = np.where(finished, scores, np.asarray(carry[1].episode_raw_return))
        return scores, finished, cut

    return play


def play_jaxpong(env, env_params, network, params, episodes: int, seed: int, epsilon: float = 0.0,
                 max_steps: int = 27_000, chunk: int = 1_000):
    """``(scores, finished, truncated)`` of ``episodes`` games played in parallel (see ``make_player``)."""
    return make_player(env, env_params, network, episodes, epsilon, max_steps, chunk)(params, seed)


def record_game(env, env_params, network, params, seed: int, max_steps: int):
    """RGB frames (one per agent step) of one greedy game, up to ``max_steps`` agent steps."""

    table = env.traced("reset_table")(env_params)  # the program the trainer and the player ran (one compile)

    @jax.jit
    def run(key, table):
        obs, state = reset_from_table(env, key, env_params, table)

        def body(c, k):
            obs, state, done = c
            action = jnp.argmax(network.apply(params, obs[None])[0])
            obs, new_state, _, terminated, truncated, _ = env.traced("transition")(k, state, action, env_params)
            frame = render.render(env.game_state(new_state))
            return (obs, new_state, done | terminated | truncated), (frame, done)

        _, (frames, done) = jax.lax.scan(body, (obs, state, jnp.bool_(False)), jax.random.split(key, max_steps))
        return frames, done

    frames, done = run(jax.random.PRNGKey(seed), table)
    keep = ~np.asarray(done)
    return np.asarray(frames)[keep]
