"""``--polish``: once a greedy evaluation reaches ``--polish-score``, the run acts with
``--polish-epsilon`` and stores ``--polish-reward-step`` as its time cost. Before that the run must be
the run without the flag, bit for bit (``test_runs``' EMA run carries an unreached polish score and
is compared with the plain run there); after it, every step must act and store what the flags say."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tiny_runs import TINY as TINY_FLAGS
from train.config import Config, from_args
from train.loop import learner_reward, make_train
from train.rundir import Paths
from train.run import RunRecord, parse_args

# The tiny runs' settings, with epsilon's decay shortened to 100 agent steps so that one chunk sees all of it.
TINY = dataclasses.replace(from_args(parse_args(TINY_FLAGS)), epsilon_decay_steps=100)


@pytest.mark.parametrize("flags, message", [
    ({"polish_score": 21.5}, "invalid --polish-score 21.5: must be a Pong score in [-21, 21]"),
    ({"polish_epsilon": 1.5}, "invalid --polish-epsilon 1.5: must be in [0, 1]"),
    ({"polish_reward_step": float("inf")}, "invalid --polish-reward-step inf: must be a finite number"),
    ({"polish": True, "eval_every": 0}, "invalid --polish True: is started by a greedy evaluation, and --eval-every is 0"),
])  # fmt: skip
def test_bad_polish_flags_are_refused_by_name(flags, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        Config(**flags).validate()


def test_the_polish_time_cost_replaces_the_step_reward_once_polishing():
    reward = jnp.array([0.0, 75.0, -75.0, 0.0], jnp.float32)
    info = {"shaping_aligned": jnp.zeros(4, jnp.float32), "shaping_hit": jnp.zeros(4, jnp.float32)}
    config = Config(polish=True, reward_step=-0.5, polish_reward_step=-0.25)
    before = learner_reward(config, reward, info, jnp.int32(0), jnp.bool_(False))
    after = learner_reward(config, reward, info, jnp.int32(0), jnp.bool_(True))
    np.testing.assert_array_equal(np.asarray(before), [-0.5, 74.5, -75.5, -0.5])
    np.testing.assert_array_equal(np.asarray(after), [-0.25, 74.75, -75.25, -0.25])
    assert Config().polish is False  # off by default


def test_a_begun_polish_phase_acts_with_its_epsilon_and_stores_its_time_cost():
    """One chunk on the schedule, then ``start_polish`` and a second chunk: every step of the second
    acts with the polish epsilon (0.5 here, far from the schedule's) and stores the env's reward plus
    the polish time cost; the first stored the env's reward alone. The flag is state, so a checkpoint
    carries it."""
    config = dataclasses.replace(TINY, polish=True, polish_epsilon=0.5, polish_reward_step=-0.25)
    trainer = make_train(config)
    state = trainer.init(jax.random.PRNGKey(0))
    assert not bool(state.polishing)
    state, first = trainer.run_chunk(state)
    epsilon = np.asarray(first["epsilon"])
    assert epsilon[0, 0] == 1.0 and np.isclose(epsilon[-1, 0], 0.01)  # the schedule: 1 to 0.01 in 100 agent steps
    state = trainer.start_polish(state)
    assert bool(state.polishing) and float(state.epsilon) == 0.5
    state, second = trainer.run_chunk(state)
    np.testing.assert_array_equal(np.asarray(second["epsilon"]), np.float32(0.5))
    assert bool(state.polishing) and float(state.epsilon) == 0.5
    rewards = np.asarray(state.buffer.rewards)  # (steps, envs), written from step 0
    scale = config.reward_scale
    np.testing.assert_array_equal(np.isin(rewards[:64], np.float32([0.0, 75.0 * scale, -75.0 * scale])), True)
    polished = np.float32([-0.25 * scale, (75.0 - 0.25) * scale, (-75.0 - 0.25) * scale])
    np.testing.assert_array_equal(np.isin(rewards[64:128], polished), True)
    # A sanity check beside the epsilon above, which is what shows the exploration: every action is taken.
    actions = np.asarray(state.buffer.actions[64:128])
    assert len(np.unique(actions)) == trainer.env.num_actions


def test_start_polish_needs_the_flag():
    trainer = make_train(TINY)
    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    assert state.polishing is None  # no flag, no extra state: the checkpoint a run always had
    with pytest.raises(ValueError, match="the polish phase needs --polish"):
        trainer.start_polish(state)


def test_the_first_evaluation_at_the_score_begins_the_phase_once_and_a_resume_remembers(tmp_path):
    config = Config(polish=True, polish_score=18.0)
    (tmp_path / "checkpoints").mkdir()
    record = RunRecord(Paths.of(tmp_path), config, True, None)

    def evaluate(step, scores):
        scores = np.asarray(scores, np.float32)
        return record.add_evaluation(step, 0.0, {"w": np.zeros(1)}, scores, np.ones(scores.size, bool), lambda m: None)

    assert not record.polish_due(evaluate(100, [17.0, 18.9]))  # mean 17.95
    row = evaluate(200, [18.0, 18.0])
    assert record.polish_due(row)
    record.polish_from = 200
    assert not record.polish_due(evaluate(300, [21.0, 21.0]))  # once only
    meta = record.meta(300, 0.0)
    assert meta["polish_from"] == 200
    resumed = RunRecord(Paths.of(tmp_path), config, True, meta)
    assert resumed.polish_from == 200 and not resumed.polish_due(row)
    plain = RunRecord(Paths.of(tmp_path / "x"), Config(), False, None)
    assert not plain.polish_due(row)  # without --polish, never


def test_a_population_begins_the_phase_agent_by_agent():
    """``--seeds`` (a vmapped population): ``start_polish(state, k)`` sets agent k's flag and epsilon
    alone, and leaves both leaves placed as a chunk returns them."""
    trainer = make_train(dataclasses.replace(TINY, polish=True, polish_epsilon=0.25), agents=2)
    state = trainer.init(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)]))
    polished = trainer.start_polish(state, 1)
    np.testing.assert_array_equal(np.asarray(polished.polishing), [False, True])
    np.testing.assert_array_equal(np.asarray(polished.epsilon), np.float32([1.0, 0.25]))
    assert polished.polishing.sharding == state.polishing.sharding and polished.epsilon.sharding == state.epsilon.sharding
    both = trainer.start_polish(polished, 0)
    np.testing.assert_array_equal(np.asarray(both.polishing), [True, True])
