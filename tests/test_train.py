"""The DQN trainer's parts: replay buffer, targets, update, network, the config reaching the env.
Expected values are worked out by hand in the comments. Whole runs are in test_runs.py."""

from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import buffer as replay
from train.network import NatureQNetwork, PatchConv, ShiftConv
from train.update import advantage_learning_targets, make_optimizer, make_update, td_targets

ROOT = Path(__file__).resolve().parents[1]


# --- replay buffer ---------------------------------------------------------------------------------


def _obs(value, n=1):
    """(n, 4, 2, 2) stacks whose newest frame is filled with ``value``."""
    return jnp.full((n, 4, 2, 2), value, jnp.uint8)


def _filled(values, firsts, dones, capacity):
    buf = replay.init(capacity, 1, frame_shape=(2, 2))
    for v, f, d in zip(values, firsts, dones):
        buf = replay.add(buf, _obs(v), jnp.array([v % 3]), jnp.array([float(v)]), jnp.array([d]), jnp.array([f]))
    return buf


def _stack_values(buf, t):
    return [int(x) for x in np.asarray(replay.stack_at(buf, t, 0))[:, 0, 0]]


def test_stacks_are_rebuilt_without_crossing_episode_boundaries():
    # Frames 1..8; an episode starts at t=0 and at t=5 (the step after the done at t=4).
    buf = _filled(range(1, 9), firsts=[1, 0, 0, 0, 0, 1, 0, 0], dones=[0, 0, 0, 0, 1, 0, 0, 0], capacity=16)
    assert _stack_values(buf, 0) == [1, 1, 1, 1]  # padded with the episode's first frame
    assert _stack_values(buf, 2) == [1, 1, 2, 3]
    assert _stack_values(buf, 4) == [2, 3, 4, 5]
    assert _stack_values(buf, 5) == [6, 6, 6, 6]  # new episode: nothing from the old one
    assert _stack_values(buf, 7) == [6, 6, 7, 8]


def test_circular_wrap_keeps_the_newest_steps():
    buf = _filled(range(1, 11), firsts=[1] + [0] * 9, dones=[0] * 10, capacity=6)  # 6 slots, 10 writes
    assert int(buf.count) == 10
    assert [int(v) for v in np.asarray(buf.frames[:, 0, 0, 0])] == [7, 8, 9, 10, 5, 6]
    assert _stack_values(buf, 9) == [7, 8, 9, 10]
    low, high = replay.valid_range(buf, n_step=1)
    # Oldest stored step is t=4; a stack needs t-3 stored -> t >= 7; a next step needs t <= 8.
    assert (int(low), int(high)) == (7, 8)


def test_sampling_draws_only_valid_indices():
    buf = _filled(range(1, 11), firsts=[1] + [0] * 9, dones=[0] * 10, capacity=6)
    batch = replay.sample(buf, jax.random.PRNGKey(0), 512, n_step=1, gamma=0.9)
    newest = np.asarray(batch["obs"])[:, -1, 0, 0]
    assert set(newest) <= {8, 9}  # steps 7 and 8 hold frames 8 and 9
    assert set(newest) == {8, 9}
    np.testing.assert_array_equal(np.asarray(batch["next_obs"])[:, -1, 0, 0], newest + 1)
    assert not bool(replay.can_sample(_filled([1, 2], [1, 0], [0, 0], 6), n_step=3))


def test_n_step_returns_stop_at_the_episode_end():
    # Rewards equal the frame value; the episode ends after t=2.
    buf = _filled(range(1, 9), firsts=[1, 0, 0, 1, 0, 0, 0, 0], dones=[0, 0, 1, 0, 0, 0, 0, 0], capacity=16)
    batch = replay.sample(buf, jax.random.PRNGKey(1), 256, n_step=3, gamma=0.5)
    t = np.asarray(batch["obs"])[:, -1, 0, 0] - 1  # frame value v sits at t = v - 1
    returns, discounts = np.asarray(batch["returns"]), np.asarray(batch["discounts"])
    expected = {
        0: (1 + 0.5 * 2 + 0.25 * 3, 0.0),  # r0 + g r1 + g^2 r2, episode ends at t=2: no bootstrap
        1: (2 + 0.5 * 3, 0.0),  # cut after the done at t=2
        2: (3.0, 0.0),
        3: (4 + 0.5 * 5 + 0.25 * 6, 0.125),  # a full 3 steps: bootstrap with g^3
        4: (5 + 0.5 * 6 + 0.25 * 7, 0.125),
    }
    seen = set()
    for ti, r, d in zip(t, returns, discounts):
        np.testing.assert_allclose((r, d), expected[int(ti)], rtol=1e-6)
        seen.add(int(ti))
    assert seen == set(expected)


def test_a_million_transitions_fit_in_7_5_gb():
    shapes = jax.eval_shape(lambda: replay.init(1_000_000, 8))
    nbytes = sum(np.prod(x.shape) * x.dtype.itemsize for x in jax.tree_util.tree_leaves(shapes))
    assert nbytes <= 7.5e9, nbytes
    assert nbytes >= 1_000_000 * 84 * 84  # every frame is really stored


# --- targets and update ----------------------------------------------------------------------------


def test_one_step_targets_by_hand():
    q_next = jnp.array([[1.0, 5.0, 2.0], [0.5, -1.0, 3.0]])
    # r + gamma * max_a Q_target(s', a); the second transition ended (discount 0).
    out = td_targets(jnp.array([1.0, 2.0]), jnp.array([0.99, 0.0]), q_next)
    np.testing.assert_allclose(np.asarray(out), [1.0 + 0.99 * 5.0, 2.0])


def test_n_step_targets_by_hand():
    # returns = r0 + g r1 + g^2 r2 = 1 + 0.9*0 + 0.81*2 = 2.62, bootstrap g^3 = 0.729.
    out = td_targets(jnp.array([2.62]), jnp.array([0.729]), jnp.array([[4.0, 1.0]]))
    np.testing.assert_allclose(np.asarray(out), [2.62 + 0.729 * 4.0], rtol=1e-6)


def test_double_dqn_targets_by_hand():
    q_target = jnp.array([[1.0, 5.0, 2.0]])
    q_online = jnp.array([[9.0, 0.0, 3.0]])  # online picks action 0; the target network values it 1.0
    out = td_targets(jnp.array([0.5]), jnp.array([0.9]), q_target, q_online)
    np.testing.assert_allclose(np.asarray(out), [0.5 + 0.9 * 1.0])


def test_advantage_learning_targets_by_hand():
    # Q_target(s) = [1, 3, 2]: the action taken (0) is 2 below the greedy one (1), so alpha 0.5
    # takes 1.0 off its target; the second transition took its greedy action (0): no change.
    q_target = jnp.array([[1.0, 3.0, 2.0], [0.5, 0.2, 0.1]])
    out = advantage_learning_targets(jnp.array([1.5, 2.0]), q_target, jnp.array([0, 0]), 0.5)
    np.testing.assert_allclose(np.asarray(out), [1.5 - 0.5 * 2.0, 2.0])


def test_the_advantage_learning_loss_takes_the_gap_from_the_target_network_on_obs():
    """``make_loss(..., advantage_learning=alpha)`` against the targets written out: Double DQN's
    from s', minus alpha times the target network's gap at s for the action taken."""
    from train.update import make_loss

    batch = _random_batch(np.random.default_rng(3), 16)
    net = NatureQNetwork(num_actions=3)
    params = net.init(jax.random.PRNGKey(0), batch["obs"][:1])
    target = net.init(jax.random.PRNGKey(1), batch["obs"][:1])
    q_next_t, q_next_o = net.apply(target, batch["next_obs"]), net.apply(params, batch["next_obs"])
    bootstrap = np.take_along_axis(np.asarray(q_next_t), np.argmax(np.asarray(q_next_o), -1)[:, None], -1)[:, 0]
    q_t = np.asarray(net.apply(target, batch["obs"]))
    actions = np.asarray(batch["actions"])
    gap = q_t.max(-1) - q_t[np.arange(16), actions]
    assert gap.min() == 0 and gap.max() > 0  # some actions taken are the target's greedy ones, some not
    targets = np.asarray(batch["returns"]) + np.asarray(batch["discounts"]) * bootstrap - 0.9 * gap
    q_taken = np.asarray(net.apply(params, batch["obs"]))[np.arange(16), actions]
    error = np.abs(q_taken - targets)
    expected = np.mean(np.where(error <= 1.0, 0.5 * error**2, error - 0.5))
    loss, _ = make_loss(net.apply, True, 1.0, advantage_learning=0.9)(params, target, batch)
    plain, _ = make_loss(net.apply, True, 1.0)(params, target, batch)
    np.testing.assert_allclose(float(loss), expected, rtol=1e-5)
    assert abs(float(loss) - float(plain)) > 1e-4


def test_advantage_learning_reaches_the_update_and_is_refused_out_of_range(monkeypatch):
    from train import loop
    from train.config import Config

    seen = []
    real = loop.make_update
    monkeypatch.setattr(loop, "make_update", lambda *a, **k: seen.append((a, k)) or real(*a, **k))
    loop.make_train(Config(num_envs=2, buffer_size=64, batch_size=4, advantage_learning=0.75))
    (args, kwargs), = seen
    assert 0.75 in args or kwargs.get("advantage_learning") == 0.75
    assert Config().advantage_learning == 0.0
    for bad in (1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match=rf"invalid --advantage-learning {bad}: must be in \[0, 1\)"):
            Config(advantage_learning=bad).validate()


def _random_batch(rng, n):
    """A replay batch of ``n`` uniform-noise transitions, 3 actions."""
    return {
        "obs": jnp.asarray(rng.integers(0, 256, (n, 4, 84, 84), dtype=np.uint8)),
        "next_obs": jnp.asarray(rng.integers(0, 256, (n, 4, 84, 84), dtype=np.uint8)),
        "actions": jnp.asarray(rng.integers(0, 3, n), jnp.int32),
        "returns": jnp.asarray(rng.normal(size=n), jnp.float32),
        "discounts": jnp.full(n, 0.97, jnp.float32),
    }


def test_one_update_lowers_the_loss_on_a_fixed_batch():
    net = NatureQNetwork(num_actions=3)
    batch = _random_batch(np.random.default_rng(0), 32)
    params = net.init(jax.random.PRNGKey(0), batch["obs"][:1])
    optimizer = make_optimizer(1e-4, 1.5e-4, 10.0)
    update = jax.jit(make_update(net.apply, optimizer, double_dqn=True, huber_delta=1.0))
    opt_state = optimizer.init(params)
    new_params, opt_state, loss_before, _ = update(params, params, opt_state, batch)
    _, _, loss_after, _ = update(new_params, params, opt_state, batch)
    assert float(loss_after) < float(loss_before)


def test_learning_rate_holds_then_falls_linearly_then_holds_at_its_final_value():
    # A constant gradient g gives Adam bias-corrected moments m = g, v = g^2, so each step moves a
    # parameter by lr * |g| / (|g| + eps): with |g| = 1 and eps = 1e-8, by lr itself.
    optimizer = make_optimizer(1e-3, 1e-8, 1e9, final_learning_rate=1e-4, decay_begin=2, decay_updates=3)
    params = {"w": jnp.zeros(())}
    opt_state = optimizer.init(params)
    steps = []
    for _ in range(7):
        updates, opt_state = optimizer.update({"w": jnp.ones(())}, opt_state, params)
        steps.append(-float(updates["w"]))
    # Updates 0..2 at 1e-3 (the fall starts after update 2), then 1e-3 - 9e-4 * k/3 for k = 1, 2, 3,
    # then held at 1e-4. (Adam's float32 bias correction is good to about 1e-5 relative.)
    np.testing.assert_allclose(steps, [1e-3, 1e-3, 1e-3, 7e-4, 4e-4, 1e-4, 1e-4], rtol=1e-4)


def test_a_constant_learning_rate_when_no_final_rate_is_given():
    optimizer = make_optimizer(1e-3, 1e-8, 1e9)
    params = {"w": jnp.zeros(())}
    opt_state = optimizer.init(params)
    for _ in range(3):
        updates, opt_state = optimizer.update({"w": jnp.ones(())}, opt_state, params)
        np.testing.assert_allclose(-float(updates["w"]), 1e-3, rtol=1e-4)


@pytest.mark.parametrize("num_envs, learning_starts, train_every", [(8, 20_000, 1), (2, 128, 1), (3, 10, 2), (4, 0, 3)])
def test_updates_by_counts_the_vector_steps_that_update(num_envs, learning_starts, train_every):
    from train.config import Config

    config = Config(num_envs=num_envs, learning_starts=learning_starts, train_every=train_every)
    for agent_steps in (0, 1, learning_starts, learning_starts + 5 * num_envs, 50_000):
        # The trainer updates at vector step v (0-based) when v % train_every == 0 and
        # v * num_envs >= learning_starts; agent_steps taken means vector steps 0 .. agent_steps // num_envs - 1.
        expected = sum(1 for v in range(agent_steps // num_envs) if v % train_every == 0 and v * num_envs >= learning_starts)
        assert config.updates_by(agent_steps) == expected, agent_steps


LAYERS = [(32, 8, 4, (3, 84, 84, 4)), (64, 4, 2, (3, 20, 20, 32)), (64, 3, 1, (3, 9, 9, 64))]


def _flax_conv_network(num_actions):
    """The Nature CNN with ``flax.linen.Conv`` layers (XLA convolutions): the reference."""

    class LinenConv(nn.Module):
        features: int
        kernel_size: int
        stride: int

        @nn.compact
        def __call__(self, x):
            k, s = self.kernel_size, self.stride
            kernel = self.param("kernel", nn.initializers.lecun_normal(), (k, k, x.shape[-1], self.features))
            bias = self.param("bias", nn.initializers.zeros, (self.features,))
            out = jax.lax.conv_general_dilated(x, kernel, (s, s), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                               precision=jax.lax.Precision.HIGHEST)
            return out + bias

    return NatureQNetwork(num_actions=num_actions, convs=(LinenConv,) * 3)


@pytest.mark.parametrize("conv", [ShiftConv, PatchConv])
@pytest.mark.parametrize("features, k, s, shape", LAYERS)
def test_conv_layers_equal_flax_conv_with_their_gradients(conv, features, k, s, shape):
    x = jnp.asarray(np.random.default_rng(0).normal(size=shape).astype(np.float32))
    layer = conv(features, k, s)
    params = layer.init(jax.random.PRNGKey(0), x)
    reference = nn.Conv(features, (k, k), strides=(s, s), padding="VALID", precision=jax.lax.Precision.HIGHEST)
    np.testing.assert_allclose(np.asarray(layer.apply(params, x)), np.asarray(reference.apply(params, x)), atol=2e-5)
    # Gradients of a loss that weighs every output differently, for the kernel, bias and input.
    weights = jnp.asarray(np.random.default_rng(1).normal(size=reference.apply(params, x).shape).astype(np.float32))
    grads = jax.grad(lambda p, x: jnp.sum(jnp.tanh(layer.apply(p, x)) * weights), (0, 1))(params, x)
    expected = jax.grad(lambda p, x: jnp.sum(jnp.tanh(reference.apply(p, x)) * weights), (0, 1))(params, x)
    for got, want in zip(jax.tree.leaves(grads), jax.tree.leaves(expected)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0, atol=2e-5 * float(jnp.abs(want).max()))


def test_the_network_and_its_update_gradient_equal_the_flax_conv_network():
    """The trainer's network against the same parameters in flax.linen.Conv layers: Q-values and the
    gradient of the DQN loss (Double DQN targets from a separate target network)."""
    from train.update import make_loss

    batch = _random_batch(np.random.default_rng(2), 8)
    net, reference = NatureQNetwork(num_actions=3), _flax_conv_network(3)
    params = net.init(jax.random.PRNGKey(0), batch["obs"][:1])
    target = net.init(jax.random.PRNGKey(1), batch["obs"][:1])
    assert jax.tree.structure(params) == jax.tree.structure(reference.init(jax.random.PRNGKey(0), batch["obs"][:1]))
    q, q_ref = net.apply(params, batch["obs"]), reference.apply(params, batch["obs"])
    np.testing.assert_allclose(np.asarray(q), np.asarray(q_ref), rtol=0, atol=1e-5 * float(jnp.abs(q_ref).max()))
    grads = jax.grad(lambda p: make_loss(net.apply, True, 1.0)(p, target, batch)[0])(params)
    expected = jax.grad(lambda p: make_loss(reference.apply, True, 1.0)(p, target, batch)[0])(params)
    for path, got in jax.tree_util.tree_leaves_with_path(grads):
        want = np.asarray(dict(jax.tree_util.tree_leaves_with_path(expected))[path])
        np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-4 * float(np.abs(want).max()), err_msg=str(path))


def test_shaping_weights_reach_the_env():
    from train.config import Config

    env, _ = Config(reward_point=1.0, reward_concede=-2.0, reward_aligned=0.0, reward_hit=4.0).make_env()
    shaping = env
    while not hasattr(shaping, "weights"):
        shaping = shaping.env
    assert shaping.weights == {"point": 1.0, "concede": -2.0, "aligned": 0.0, "hit": 4.0}


def test_repeat_action_probability_reaches_the_training_env():
    """``--repeat-action-probability`` makes PongDQN-v0 sticky per emulated frame, as ALE/Pong-v5:
    at 1 every frame repeats the reset's NOOP, so holding UP never moves the paddle."""
    import jax

    from train.config import Config

    def paddle_after_up(p):
        env, params = Config(repeat_action_probability=p).make_env()
        assert params.repeat_action_probability == p

        @jax.jit
        def run(key):
            _, state = env.initial(key, params)
            start = env.game_state(state).player_y

            def up(state, k):  # action 1 = UP
                return env.transition(k, state, 1, params)[1], None

            state, _ = jax.lax.scan(up, state, jax.random.split(key, 6))
            return start, env.game_state(state).player_y

        return tuple(int(y) for y in run(jax.random.PRNGKey(0)))

    start, moved = paddle_after_up(0.0)
    assert moved != start
    start, stuck = paddle_after_up(1.0)
    assert stuck == start
    with pytest.raises(ValueError, match="invalid --repeat-action-probability 1.5: must be in"):
        Config(repeat_action_probability=1.5).validate()


def test_the_bonus_fade_leaves_the_learner_the_points_alone():
    """``--bonus-fade-start/end``: before the fade the learner's reward is the env's; after it, the
    reward of the same trajectory in an env without bonuses (aligned 0, hit 0); in between, the
    straight line between the two (a quarter of the way along at 3/4 of the window left)."""
    from train.config import Config
    from train.loop import learner_reward

    config = Config(reward_aligned=0.15, reward_hit=30.0, bonus_fade_start=1_000, bonus_fade_end=5_000)  # the bonuses are off by default
    shaped, params = config.make_env()
    points_only, _ = Config(reward_aligned=0.0, reward_hit=0.0).make_env()

    def rollout(env):
        def body(state, k):
            ka, ks = jax.random.split(k)
            _, state, reward, *_, info = env.transition(ks, state, jax.random.randint(ka, (), 0, env.num_actions), params)
            return state, (reward, info)

        _, state = env.initial(jax.random.PRNGKey(0), params)
        return jax.lax.scan(body, state, jax.random.split(jax.random.PRNGKey(1), 3_000))[1]

    reward, info = jax.jit(lambda: rollout(shaped))()
    points_reward, _ = jax.jit(lambda: rollout(points_only))()
    assert float(info["shaping_hit"].sum()) > 0 and float(info["shaping_aligned"].sum()) > 0  # bonuses were paid
    assert np.any(np.asarray(reward) != np.asarray(points_reward))

    def at(agent_steps):
        return np.asarray(learner_reward(config, reward, info, jnp.int32(agent_steps)))

    np.testing.assert_array_equal(at(0), np.asarray(reward))
    np.testing.assert_array_equal(at(1_000), np.asarray(reward))
    np.testing.assert_allclose(at(5_000), np.asarray(points_reward), rtol=0, atol=1e-4)
    np.testing.assert_allclose(at(900_000), np.asarray(points_reward), rtol=0, atol=1e-4)
    # 2,000: (5,000 - 2,000) / 4,000 = 3/4 of the bonuses left.
    np.testing.assert_allclose(at(2_000), 0.25 * np.asarray(points_reward) + 0.75 * np.asarray(reward), rtol=0, atol=1e-4)
    assert learner_reward(Config(), reward, info, jnp.int32(10**6)) is reward  # no fade: the env's reward


def test_the_step_reward_is_added_to_every_stored_step():
    """``--reward-step``: the learner's reward is the env's plus the step reward on every step, points
    included, and on top of the bonus fade; the env itself pays nothing for time."""
    from train.config import Config
    from train.loop import learner_reward

    reward = jnp.array([0.0, 75.0, -75.0, 0.0, 30.0], jnp.float32)
    info = {"shaping_aligned": jnp.zeros(5, jnp.float32), "shaping_hit": jnp.array([0, 0, 0, 0, 30.0], jnp.float32)}
    cost = learner_reward(Config(reward_step=-0.25), reward, info, jnp.int32(0))
    np.testing.assert_array_equal(np.asarray(cost), [-0.25, 74.75, -75.25, -0.25, 29.75])
    faded = Config(reward_hit=30.0, bonus_fade_start=0, bonus_fade_end=100, reward_step=-0.25)
    np.testing.assert_array_equal(np.asarray(learner_reward(faded, reward, info, jnp.int32(100))),
                                  [-0.25, 74.75, -75.25, -0.25, -0.25])  # the hit bonus faded out, the cost stays
    assert Config().reward_step == 0.0
    env, params = Config(reward_step=-0.25).make_env()
    plain, _ = Config().make_env()
    assert repr(env) == repr(plain)  # a cost the learner adds, not a change of the env
    with pytest.raises(ValueError, match="invalid --reward-step nan: must be a finite number"):
        Config(reward_step=float("nan")).validate()


@pytest.mark.parametrize("flags, message", [
    ({"bonus_fade_start": 500, "bonus_fade_end": 400}, "invalid --bonus-fade-end 400: must be >= --bonus-fade-start 500"),
    ({"bonus_fade_end": -1}, "invalid --bonus-fade-end -1: must be >= 0"),
    ({"bonus_fade_start": -5, "bonus_fade_end": 10}, "invalid --bonus-fade-start -5: must be >= 0"),
    ({"bonus_fade_end": 10, "env": "Pong-v5"}, "invalid --bonus-fade-end 10: fades PongDQN-v0's shaping bonuses"),
    ({"bonus_fade_end": 10}, "invalid --bonus-fade-end 10: fades the aligned and hit bonuses, and --reward-aligned and --reward-hit are both 0"),
])
def test_a_bad_bonus_fade_is_refused_by_name(flags, message):
    from train.config import Config

    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Config(**flags).validate()
