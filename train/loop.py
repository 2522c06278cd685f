"""The whole DQN loop as pure functions, jitted in ``lax.scan`` chunks.

``make_train(config)`` returns a ``Trainer`` with ``init(rng) -> TrainState`` and
``run_chunk(state) -> (state, outputs)``: ``config.chunk_steps`` vector-env steps of acting
(epsilon-greedy in N vmapped envs), writing the replay buffer, an update every ``train_every``
steps once ``learning_starts`` transitions are in, and hard target copies. Nothing per step goes
through Python: the host sees only a chunk's per-step outputs (which envs finished an episode,
that episode's statistics, and the probe Q-values at that moment), from which it writes metrics.
``train(rng)`` runs all chunks in a single jitted call, PureJaxRL style, for those who want it.

Data parallel: the step runs under ``shard_map`` over a 1-D mesh of ``config.devices`` devices
(axis ``"data"``; one device is the same code on a mesh of one). Envs, the replay buffer and the
per-env statistics are split by env across devices; parameters, optimizer state, epsilon, RNG and
counters are replicated. Random numbers are drawn for the whole batch and sliced (``Shards``), each
update's batch is drawn over all envs, and gradients are averaged across devices, so D devices
compute what one device computes with the same global env count and batch.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import NamedSharding, SingleDeviceSharding
from jax.sharding import PartitionSpec as P

from jaxpong.core import reset_from_table
from jaxpong.sharding import Shards
from jaxpong.vector import VectorEnv
from train import buffer as replay
from train.distributed import to_devices
from train.config import Config
from train.network import NatureQNetwork
from train.update import make_optimizer, make_update


@struct.dataclass
class EpisodeAccumulators:
    """Per env, over the current episode: sums for mean max-Q and mean loss, and the max Q."""

    q_sum: jax.Array
    q_max: jax.Array
    loss_sum: jax.Array
    loss_count: jax.Array


@struct.dataclass
class TrainState:
    params: object
    target_params: object
    opt_state: object
    env_state: object
    obs: jax.Array
    first: jax.Array  # (N,) the current observation starts an episode
    buffer: replay.ReplayBuffer
    acc: EpisodeAccumulators
    probe_obs: jax.Array  # (P, 4, 84, 84) fixed observations for the Q snapshots
    epsilon: jax.Array
    rng: jax.Array
    vector_steps: jax.Array  # int32
    updates: jax.Array  # int32
    episodes: jax.Array  # int32 finished episodes
    # The moving average of ``params`` (``--ema-decay``) that evaluations also play; None without one,
    # so a run without it keeps the state, and the checkpoint, it always had.
    ema_params: object = None
    # Whether the polish phase (``--polish``) has begun: a bool the host sets after the evaluation
    # that starts it; None without ``--polish``, so such a run keeps the state it always had.
    polishing: object = None


def _zero_acc(n):
    z = jnp.zeros(n, jnp.float32)
    return EpisodeAccumulators(q_sum=z, q_max=jnp.full(n, -jnp.inf, jnp.float32), loss_sum=z, loss_count=jnp.zeros(n, jnp.int32))


@dataclasses.dataclass(frozen=True)
class Trainer:
    config: Config
    env: object
    env_params: object
    vector_env: VectorEnv
    network: NatureQNetwork
    init: object  # rng -> TrainState
    run_chunk: object  # TrainState -> (TrainState, outputs)
    greedy_action: object  # (params, obs) -> actions
    mesh: object  # jax.sharding.Mesh over the run's devices, axis "data"
    state_specs: object  # TrainState of PartitionSpecs (a prefix of the state's tree)
    agents: int = 0  # 0: one agent; K: a population, every state leaf with a leading axis of K

    @property
    def agent_steps_per_chunk(self) -> int:
        return self.config.chunk_steps * self.config.num_envs

    def num_chunks(self) -> int:
        return math.ceil(self.config.total_steps / self.agent_steps_per_chunk)

    def state_shardings(self, state):
        """The sharding of every leaf of ``state`` (e.g. a checkpoint being put back on devices).
        On one device, each leaf is placed as a chunk returns it (a population's chunk is a plain
        ``jit``, one agent's a one-device ``shard_map`` that replicates): a state placed any other
        way would make the chunk compile a second program for it."""
        if self.agents:
            return jax.tree_util.tree_map(lambda _: SingleDeviceSharding(self.mesh.devices.flat[0]), state)
        if self.mesh.size == 1:
            return jax.tree_util.tree_map(lambda _: NamedSharding(self.mesh, P()), state)
        return jax.tree_util.tree_map(
            lambda spec, sub: jax.tree_util.tree_map(lambda _: NamedSharding(self.mesh, spec), sub),
            self.state_specs, state, is_leaf=lambda x: isinstance(x, P))

    def agent_state(self, state, k: int):
        """Agent ``k``'s state out of a population's (a one-agent trainer's state)."""
        return jax.tree_util.tree_map(lambda x: x[k], state)

    def agent_outputs(self, outputs, k: int):
        """Agent ``k``'s part of a population chunk's outputs (steps first, as a one-agent chunk's)."""
        return jax.tree_util.tree_map(lambda x: x[:, k], outputs)

    def start_polish(self, state, k: int = 0):
        """``state`` with the polish phase (``--polish``) begun for agent ``k`` (the only one of a
        one-agent trainer): from the next step on it acts with ``polish_epsilon`` and stores
        ``polish_reward_step``. The two leaves go back where a chunk expects them, so the chunk's
        program is the one it had."""
        if not self.config.polish:
            raise ValueError("the polish phase needs --polish (this run's state has no polishing flag)")
        if self.agents:
            polishing, epsilon = (np.array(jax.device_get(x)) for x in (state.polishing, state.epsilon))
            polishing[k], epsilon[k] = True, self.config.polish_epsilon
        else:
            polishing, epsilon = np.bool_(True), np.float32(self.config.polish_epsilon)
        where = self.state_shardings(state)
        polishing, epsilon = to_devices((polishing, epsilon), (where.polishing, where.epsilon))
        return state.replace(polishing=polishing, epsilon=epsilon)

    def train(self, rng):
        """Every chunk in one call: ``(final_state, stacked outputs)``."""

        def body(state, _):
            return self.run_chunk(state)

        return jax.lax.scan(body, self.init(rng), None, length=self.num_chunks())


def make_train(config: Config, agents: int = 0) -> Trainer:
    """The trainer of one agent (``agents=0``), or of a population of ``agents`` independent agents
    in one jitted program: every state leaf gets a leading agent axis, ``init`` takes one key per
    agent (shape ``(agents, 2)``) and a chunk's outputs are ``(chunk_steps, agents, ...)``. Agent
    ``k`` computes what a one-agent trainer computes from key ``k`` (up to float rounding of the
    batched products), so a population runs seeds side by side; on one device only."""
    config.validate()
    if agents < 0:
        raise ValueError(f"invalid agents {agents}: must be >= 0 (0 = one agent, no agent axis)")
    env, env_params = config.make_env()
    if len(env.observation_shape) != 3:
        raise ValueError(f"--env {config.env} gives observations of shape {env.observation_shape}; "
                         f"the Nature CNN needs a frame stack (stack, height, width) such as PongDQN-v0")
    n, a = config.num_envs, env.num_actions
    mesh = make_mesh(config.devices if not agents else 1)
    if agents and config.devices > 1:
        raise ValueError(f"invalid --devices {config.devices} for a population of {agents} agents: "
                         f"a population runs on one device (--devices 1)")
    for name in ("num_envs", "batch_size"):
        if getattr(config, name) % mesh.size:
            raise ValueError(f"invalid --{name.replace('_', '-')} {getattr(config, name)}: must split evenly "
                             f"across the run's {mesh.size} devices (see --devices)")
    shards = Shards("data", mesh.size) if mesh.size > 1 else Shards()
    venv = VectorEnv(env, n, shards)
    local_n = venv.local_envs
    network = NatureQNetwork(num_actions=a, dueling=config.dueling)
    decay_begin = config.updates_by(config.lr_decay_start)
    optimizer = make_optimizer(config.learning_rate, config.adam_eps, config.max_grad_norm,
                               config.learning_rate_final, decay_begin,
                               config.updates_by(config.lr_decay_end) - decay_begin)
    update = make_update(network.apply, optimizer, config.double_dqn, config.huber_delta, shards,
                         config.advantage_learning)
    frame_shape = env.observation_shape[1:]

    def collect_probe(key, table):
        """``probe_states`` observations from one env under uniformly random actions, 8 steps apart;
        its reset read from the reset table where the env has one."""
        key_reset, key_run = jax.random.split(key)
        obs, state = reset_from_table(env, key_reset, env_params, table)

        def body(carry, k):
            obs, state = carry
            ka, ks = jax.random.split(k)
            obs, state, *_ = env.traced("transition")(ks, state, jax.random.randint(ka, (), 0, a), env_params)
            return (obs, state), obs

        _, seen = jax.lax.scan(body, (obs, state), jax.random.split(key_run, 8 * config.probe_states))
        return seen[7::8]

    # ``init`` in pieces, each a function of the few settings it reads. On one device each piece is
    # its own jitted program, so a persistent compilation cache (``JAX_COMPILATION_CACHE_DIR``)
    # shares it between configs that differ elsewhere (a sweep's learning rates, a test's epsilon)
    # and a population reuses its agent's programs; compiled cold, the pieces take as long as the
    # one program did. Under ``shard_map`` (several devices) they are traced into one program.
    def init_network(key):
        params = network.init(key, jnp.zeros((1,) + env.observation_shape, env.observation_dtype))
        return params, params, optimizer.init(params)

    def init_envs(key_envs, key_probe, table):
        """The envs' first states (their resets from ``table``) and the probe observations: one
        program, whose env logic XLA compiles once for both."""
        return venv.initial(key_envs, env_params, table), collect_probe(key_probe, table)

    def assemble(rng, learner, envs, with_buffer=True):
        params, target_params, opt_state = learner
        (obs, env_state), probe_obs = envs
        return TrainState(
            params=params,
            target_params=target_params,
            opt_state=opt_state,
            env_state=env_state,
            obs=obs,
            first=jnp.ones(local_n, bool),
            buffer=replay.init((config.buffer_size // n) * local_n, local_n, frame_shape) if with_buffer else None,
            acc=_zero_acc(local_n),
            probe_obs=probe_obs,
            epsilon=jnp.float32(config.epsilon_start),
            rng=rng,
            vector_steps=jnp.int32(0),
            updates=jnp.int32(0),
            episodes=jnp.int32(0),
            ema_params=params if config.ema_decay else None,
            polishing=jnp.bool_(False) if config.polish else None,
        )

    def make_init(network_piece, envs_piece, assemble_piece):
        def init(rng):
            rng, k_net, k_env, k_probe = jax.random.split(rng, 4)
            # The reset table is a program of its own on one device, which the evaluation player
            # runs too (``play.make_player``): compiled once per process, not into both.
            table = venv.reset_table(env_params)
            return assemble_piece(rng, network_piece(k_net), envs_piece(k_env, k_probe, table))

        return init

    def scheduled_epsilon(state: TrainState, finished):
        if config.epsilon_schedule == "episode":
            decayed = state.epsilon * config.epsilon_decay ** finished.astype(jnp.float32)  # all devices' episodes
            return jnp.maximum(decayed, config.epsilon_min)
        frac = jnp.minimum((state.vector_steps + 1) * n / max(config.epsilon_decay_steps, 1), 1.0)
        return jnp.float32(config.epsilon_start + frac * (config.epsilon_min - config.epsilon_start))

    def epsilon_after(state: TrainState, finished):
        epsilon = scheduled_epsilon(state, finished)
        if config.polish:
            epsilon = jnp.where(state.polishing, jnp.float32(config.polish_epsilon), epsilon)
        return epsilon

    def ready_to_update(state: TrainState):
        return (
            (state.vector_steps % config.train_every == 0)
            & (state.vector_steps * n >= config.learning_starts)
            & replay.can_sample(state.buffer, config.n_step)
        )

    def act(state: TrainState):
        """One agent's vector step: act, step the envs, write the replay buffer, draw the batch.

        A sharded step has exactly two collectives, one after the other: the batch (with the episode
        count) here and the gradients in ``learn``. XLA:CPU runs each device's collectives on a
        shared thread pool, and two devices waiting at different collectives can hold every thread
        (a deadlock seen on 2 cores), so the step never leaves two collectives free to run at once.
        """
        rng, k_explore, k_random, k_env, k_update = jax.random.split(state.rng, 5)
        q = network.apply(state.params, state.obs)
        q_best = q.max(axis=-1)
        explore = shards.take(jax.random.uniform(k_explore, (n,))) < state.epsilon
        actions = jnp.where(explore, shards.take(jax.random.randint(k_random, (n,), 0, a)), jnp.argmax(q, axis=-1))
        obs, env_state, reward, terminated, truncated, info = venv.transition(k_env, state.env_state, actions, env_params)
        done = info["done"]
        reward = learner_reward(config, reward, info, state.vector_steps * n, state.polishing)
        buffer = replay.add(state.buffer, state.obs, actions, reward * config.reward_scale, done, state.first)
        state = state.replace(env_state=env_state, obs=obs, first=done, buffer=buffer, rng=rng)
        # Sampled every step (a few gathers) so that the cond in ``step`` carries only the learner's
        # arrays: a cond over the whole state would copy the replay buffer.
        batch = replay.sample(state.buffer, k_update, config.batch_size, config.n_step, config.gamma, shards)
        batch, finished = shards.combine((batch, done.sum().astype(jnp.int32)))
        return state, (q_best, info, batch, finished, ready_to_update(state))

    def learn(learner, batch):
        params, target_params, opt_state, updates, ema_params = learner
        params, opt_state, loss, _ = update(params, target_params, opt_state, batch)
        updates = updates + 1
        copy = updates % config.target_update_every == 0
        target_params = jax.tree_util.tree_map(lambda p, t: jnp.where(copy, p, t), params, target_params)
        if config.ema_decay:
            ema_params = optax.incremental_update(params, ema_params, 1.0 - config.ema_decay)
        return (params, target_params, opt_state, updates, ema_params), loss

    def record(state: TrainState, q_best, info, loss, updated, finished):
        """One agent's episode statistics after the step; epsilon and counters move on."""
        done = info["done"]
        acc = state.acc
        loss_add = jnp.where(updated, loss, 0.0)
        acc = EpisodeAccumulators(
            q_sum=acc.q_sum + q_best,
            q_max=jnp.maximum(acc.q_max, q_best),
            loss_sum=acc.loss_sum + loss_add,
            loss_count=acc.loss_count + updated.astype(jnp.int32),
        )
        length = info["episode"]["length"]
        epsilon = epsilon_after(state, finished)
        out = {
            "done": done,
            "total_reward": info["episode"]["return"],
            "score": info["episode"]["raw_return"],
            "length": length,
            "mean_q": acc.q_sum / length,
            "max_q": acc.q_max,
            "loss": jnp.where(acc.loss_count > 0, acc.loss_sum / jnp.maximum(acc.loss_count, 1), jnp.nan),
            "epsilon": jnp.broadcast_to(state.epsilon, (local_n,)),
            "nan_loss": updated & ~jnp.isfinite(loss),
        }
        fresh = _zero_acc(local_n)
        acc = jax.tree_util.tree_map(lambda f, x: jnp.where(done, f, x), fresh, acc)
        state = state.replace(
            acc=acc,
            epsilon=epsilon,
            vector_steps=state.vector_steps + 1,
            episodes=state.episodes + finished.astype(jnp.int32),
        )
        return state, out

    # One agent, or ``agents`` of them as a leading axis of every state leaf. The population's agents
    # step in lock-step and share the config, so whether to update (a function of the step count)
    # is the same for all of them. The two conds take their predicate over all agents: a vmapped
    # cond would run both branches, i.e. an update and a probe pass on every step.
    each = jax.vmap if agents else (lambda f: f)
    anyone = jnp.any if agents else (lambda x: x)

    def step(state: TrainState, _):
        state, (q_best, info, batch, finished, ready) = each(act)(state)
        learner = (state.params, state.target_params, state.opt_state, state.updates, state.ema_params)
        no_loss = jnp.full(ready.shape, jnp.nan, jnp.float32)
        learner, loss = jax.lax.cond(anyone(ready), each(learn), lambda l, b: (l, no_loss), learner, batch)
        params, target_params, opt_state, updates, ema_params = learner
        state = state.replace(params=params, target_params=target_params, opt_state=opt_state, updates=updates,
                              ema_params=ema_params)
        state, out = each(record)(state, q_best, info, loss, ready, finished)
        out["probe_q"] = jax.lax.cond(
            anyone(finished > 0),
            each(lambda p, obs: network.apply(p, obs)),
            lambda p, obs: jnp.zeros(obs.shape[:-3] + (a,), jnp.float32),
            state.params, state.probe_obs,
        )
        return state, out

    def run_chunk(state):
        return jax.lax.scan(step, state, None, length=config.chunk_steps)

    def greedy_action(params, obs):
        return jnp.argmax(network.apply(params, obs), axis=-1)

    env_axis, steps_env_axis = P("data"), P(None, "data")
    buffer_specs = replay.ReplayBuffer(frames=steps_env_axis, actions=steps_env_axis, rewards=steps_env_axis,
                                       dones=steps_env_axis, firsts=steps_env_axis, count=P())
    state_specs = TrainState(params=P(), target_params=P(), opt_state=P(), env_state=venv.state_spec(env_axis), obs=env_axis,
                             first=env_axis, buffer=buffer_specs, acc=env_axis, probe_obs=P(), epsilon=P(), rng=P(),
                             vector_steps=P(), updates=P(), episodes=P(), ema_params=P() if config.ema_decay else None,
                             polishing=P() if config.polish else None)
    per_env = {k: steps_env_axis for k in ("done", "total_reward", "score", "length", "mean_q", "max_q", "loss", "epsilon")}
    out_specs = per_env | {"probe_q": P(), "nan_loss": P()}
    pieces = (jax.jit(init_network), jax.jit(init_envs))
    if agents:
        # One device: the agent axis is vmapped, nothing is sharded. The agents start from the
        # one-agent init, stacked; their replay buffers start empty with the agent axis in place.
        state_specs = jax.tree_util.tree_map(lambda _: P(), state_specs, is_leaf=lambda x: isinstance(x, P))
        agent_init = make_init(*pieces, jax.jit(functools.partial(assemble, with_buffer=False)))
        empty = jax.eval_shape(lambda: replay.init((config.buffer_size // n) * local_n, local_n, frame_shape))

        def init_fn(keys):
            stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[agent_init(keys[k]) for k in range(agents)])
            state = stacked.replace(buffer=jax.tree_util.tree_map(lambda x: jnp.zeros((agents,) + x.shape, x.dtype), empty))
            return jax.device_put(state, SingleDeviceSharding(mesh.devices.flat[0]))  # committed, as a chunk returns it

        chunk_fn = run_chunk
    else:
        # check_vma off: replicated values (parameters after the averaged update, epsilon after the
        # summed episode count) are equal on every device by construction, which the checker cannot see.
        if mesh.size == 1:
            # Placed as a chunk returns its state (and as ``state_shardings`` puts back a checkpoint),
            # so every call of the chunk, fresh or resumed, runs one compiled program.
            init_fn = make_init(*pieces, jax.jit(assemble, out_shardings=NamedSharding(mesh, P())))
        else:
            init_fn = jax.jit(jax.shard_map(make_init(init_network, init_envs, assemble), mesh=mesh,
                                            in_specs=P(), out_specs=state_specs, check_vma=False))
        chunk_fn = jax.shard_map(run_chunk, mesh=mesh, in_specs=(state_specs,), out_specs=(state_specs, out_specs),
                                 check_vma=False)

    return Trainer(
        config=config,
        env=env,
        env_params=env_params,
        vector_env=venv,
        network=network,
        init=init_fn,
        run_chunk=jax.jit(chunk_fn, donate_argnums=0),
        greedy_action=jax.jit(greedy_action),
        mesh=mesh,
        state_specs=state_specs,
        agents=agents,
    )


def learner_reward(config: Config, reward, info, agent_steps, polishing=None):
    """The reward the learner stores for a step taken at ``agent_steps``: the env's, with its aligned
    and hit bonuses scaled down linearly from 1 at ``bonus_fade_start`` to 0 at ``bonus_fade_end``,
    plus ``reward_step`` on every step (``polish_reward_step`` instead, once ``polishing``).

    The bonuses teach the agent to meet the ball, which it learns long before it learns to score;
    left in, they keep paying for rallies it loses, so the fade leaves the end of training to the
    points alone. With points only, a rally that never ends is worth 0 to the learner, more than a
    point it might lose trying to end it; a negative ``reward_step`` makes such a rally cost
    ``reward_step / (1 - gamma)``. Neither set: the env's reward as it is."""
    if config.bonus_fade_end:
        span = max(config.bonus_fade_end - config.bonus_fade_start, 1)
        weight = jnp.clip((config.bonus_fade_end - agent_steps) / span, 0.0, 1.0).astype(jnp.float32)
        reward = reward - (1.0 - weight) * (info["shaping_aligned"] + info["shaping_hit"])
    plain = reward + jnp.float32(config.reward_step) if config.reward_step else reward
    if config.polish:
        # A select, not a sum: before the phase the stored reward is the one a run without it stores.
        return jnp.where(polishing, reward + jnp.float32(config.polish_reward_step), plain)
    return plain


def make_mesh(devices: int):
    """A 1-D mesh (axis ``"data"``) of the first ``devices`` devices of the run (0 = all of them;
    with ``jax.distributed`` that is every process's devices)."""
    available = jax.devices()
    count = devices or len(available)
    if count > len(available):
        raise ValueError(f"invalid --devices {devices}: only {len(available)} devices are available "
                         f"({available[0].platform}); use 0 for all")
    return jax.sharding.Mesh(available[:count], ("data",))
