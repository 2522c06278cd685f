"""End-to-end DQN training throughput (agent steps/s, 8 envs): this project's trainer
(``train.loop.make_train``: jaxpong env, replay buffer, acting and updates in one jitted
``lax.scan`` chunk) against a CleanRL-style loop (PyTorch DQN + EnvPool ``Pong-v5``).

Both learn at the same replay ratio from the same batch: one update of ``--batch-size`` transitions
(default: the trainer's, ``Config.batch_size``, 64) every ``--train-every`` vector steps,
i.e. one update per ``8 x train_every`` transitions (``--train-every 4``: one update per 4 vector
env steps as in CleanRL's ``train_frequency=4`` counted in vector steps, 1 per 32 transitions;
``--train-every 2``: ``train.run``'s default, 1 per 16 transitions). The update is the same in both
(Nature CNN, Double DQN targets, Huber, Adam, clip 10: ``update_step.make_torch_dqn`` for torch).

jaxpong: ``make_train(Config(num_envs=8, chunk_steps=C, buffer_size=B, batch_size=N, learning_starts=0,
train_every=T, dueling=False))``, the Nature network as on the torch side; ``init``; two warm-up ``run_chunk`` calls (the first compiles; their times are
printed), then timed calls with ``jax.block_until_ready``. The updates actually made are counted
from ``state.updates``.

CleanRL-style: ``envpool.make("Pong-v5", env_type="gymnasium", num_envs=8, batch_size=8)`` (frame
skip 4, 84x84 gray, stack 4, noop 30; CleanRL's envpool settings ``episodic_life=True,
reward_clip=True``), per vector step: the online network's Q for the 8 observations (always
computed), epsilon-greedy (epsilon 0.05 after warm-up, drawn per env), ``envs.step``, the 8
transitions written to a numpy replay buffer (obs and next_obs stored, as CleanRL's
``ReplayBuffer``), and every ``T`` steps an update on ``--batch-size`` uniformly sampled transitions (1-step
Double DQN targets: the same network work as jaxpong's 3-step ones); a hard target copy every
1000 updates. The buffer is pre-filled with ``--prefill`` random-action transitions before timing.
Torch runs with ``--torch-threads`` (default: nproc and 1, the faster is the reference: on a
loaded 2-core machine an OpenMP team of 2 can stall when one of its threads loses its core).
If EnvPool cannot be imported, gymnasium's ``AtariPreprocessing`` + ``FrameStackObservation`` in a
``SyncVectorEnv`` (ale_py ``PongNoFrameskip-v4``) is used instead and the report says so.

Measurements are interleaved: ``--rounds`` rounds, each timing every variant for about
``--block-s`` seconds (jaxpong: whole chunks, at least one), so that load from other processes hits
both sides alike; steps/s is the median over rounds, the ratio the median of per-round ratios.
Extra rows (``--no-breakdown`` drops them) time both sides without updates (acting + env + buffer
only) to show what bounds the numbers; ``jaxpong patch-conv`` (``--no-before`` drops it) is the same
trainer with the network it had before ShiftConv (``PatchConv`` layers, ``update_step.LAYER_MIXES``)
patched in for ``NatureQNetwork``: the change measured end to end. ``jaxpong dueling`` is the
trainer's default network (the dueling head: two 3136x512 streams where the Nature network has one),
and ``jaxpong dueling ema`` (``--ema-decay 0`` drops it) the same keeping a moving average of its
parameters after every update (``Config.ema_decay``): what the average costs a default run.

    PYTHONPATH=. python benchmarks/train_sps.py                     # train_every 4 and 1
    PYTHONPATH=. python benchmarks/train_sps.py --quick             # smoke run
    PYTHONPATH=. python benchmarks/train_sps.py --train-every 1 --chunk-steps 64
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import statistics
import sys
import time


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--train-every", type=int, nargs="+", default=[4, 1], help="vector steps per update (one setting per value)")
    p.add_argument("--updates-per-chunk", type=int, default=32, help="jaxpong chunk_steps = this x train_every")
    p.add_argument("--batch-size", type=int, default=None,
                   help="transitions per update, both sides (default: the trainer's Config.batch_size)")
    p.add_argument("--buffer-size", type=int, default=20_000, help="replay capacity in transitions (both sides)")
    p.add_argument("--prefill", type=int, default=2_000, help="CleanRL-style: random transitions before timing")
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--block-s", type=float, default=8.0, help="seconds per variant per round")
    p.add_argument("--torch-threads", type=int, nargs="+", default=None, help="default: nproc and 1")
    p.add_argument("--xla-flags", default=None, help="XLA_FLAGS (set before jax is imported)")
    p.add_argument("--no-envpool", action="store_true", help="use the gymnasium vector env for the CleanRL-style loop")
    p.add_argument("--no-breakdown", action="store_true", help="skip the no-update rows")
    p.add_argument("--no-before", action="store_true", help="skip the 'jaxpong patch-conv' row (the trainer with "
                   "its network before ShiftConv: PatchConv layers)")
    p.add_argument("--ema-decay", type=float, default=0.9998, help="adds a 'jaxpong dueling ema' row: the trainer with "
                   "--ema-decay (a moving average of the parameters after every update); 0 skips it")
    p.add_argument("--quick", action="store_true", help="smoke run")
    args = p.parse_args(argv)
    if args.torch_threads is None:
        args.torch_threads = sorted({os.cpu_count(), 1}, reverse=True)
    if args.quick:
        args.rounds, args.block_s, args.updates_per_chunk, args.prefill = 1, 2.0, 4, 200
        args.train_every = args.train_every[:1]
        args.buffer_size = 4_000
    return args


ARGS = parse_args() if __name__ == "__main__" else None
if ARGS is not None and ARGS.xla_flags is not None:
    os.environ["XLA_FLAGS"] = ARGS.xla_flags

import jax  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import harness  # noqa: E402
from machine import cpu_model  # noqa: E402
from update_step import LAYER_MIXES, make_torch_dqn  # noqa: E402

import train.loop as train_loop  # noqa: E402
from train.config import Config  # noqa: E402
from train.loop import make_train  # noqa: E402
from train.network import NatureQNetwork  # noqa: E402

if ARGS is not None and ARGS.batch_size is None:  # the trainer's own batch (read after XLA_FLAGS is set)
    ARGS.batch_size = Config().batch_size

GAMMA = 0.99


class JaxpongVariant:
    def __init__(self, name, num_envs, train_every, chunk_steps, buffer_size, batch_size, learning_starts=0,
                 network=None, dueling=False, ema_decay=0.0):
        """``network``: a replacement for ``train.network.NatureQNetwork`` (same constructor), patched
        into ``train.loop`` while the trainer is built (to measure a proposed network end to end)."""
        self.name = name
        self.config = Config(num_envs=num_envs, chunk_steps=chunk_steps, buffer_size=buffer_size,
                             batch_size=batch_size, learning_starts=learning_starts, train_every=train_every, gif_frames=0,
                             dueling=dueling, ema_decay=ema_decay)
        original = train_loop.NatureQNetwork
        try:
            if network is not None:
                train_loop.NatureQNetwork = network
            self.trainer = make_train(self.config)
        finally:
            train_loop.NatureQNetwork = original
        t0 = time.perf_counter()
        self.state = jax.block_until_ready(self.trainer.init(jax.random.PRNGKey(0)))
        self.init_s = time.perf_counter() - t0
        self.warm_s = []
        for _ in range(2):
            t0 = time.perf_counter()
            self.chunk()
            self.warm_s.append(time.perf_counter() - t0)
        self.updates = 0

    def chunk(self):
        before = int(self.state.updates)
        self.state, out = self.trainer.run_chunk(self.state)
        jax.block_until_ready((self.state, out))
        return self.config.chunk_steps * self.config.num_envs, int(self.state.updates) - before

    def describe_warmup(self):
        return f"init {self.init_s:.1f} s, first chunk (compile) {self.warm_s[0]:.1f} s, second {self.warm_s[1]:.2f} s"


def make_envs(num_envs, use_envpool):
    """(envs, num_actions, kind): EnvPool Pong-v5 or, failing that, gymnasium's vector env."""
    why = None
    if use_envpool:
        try:
            import envpool

            envs = envpool.make("Pong-v5", env_type="gymnasium", num_envs=num_envs, batch_size=num_envs,
                                num_threads=min(num_envs, os.cpu_count()), episodic_life=True, reward_clip=True, seed=1)
            return envs, envs.action_space.n, f"EnvPool {envpool.__version__} Pong-v5"
        except Exception as e:  # noqa: BLE001
            why = f"{type(e).__name__}: {e}"
            print(f"EnvPool unavailable ({why}); using gymnasium AtariPreprocessing in a SyncVectorEnv instead")
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)

    def thunk():
        env = gym.make("PongNoFrameskip-v4")
        env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84, grayscale_obs=True)
        return gym.wrappers.FrameStackObservation(env, 4)

    envs = gym.vector.SyncVectorEnv([thunk for _ in range(num_envs)])
    kind = "gymnasium SyncVectorEnv(AtariPreprocessing(PongNoFrameskip-v4)) + FrameStack 4"
    return envs, envs.single_action_space.n, kind + (f" (EnvPool unavailable: {why})" if why else "")


class CleanRLVariant:
    """The CleanRL-style DQN loop; one instance per torch thread count (envs shared)."""

    def __init__(self, name, envs, num_actions, train_every, buffer_size, batch_size, prefill, threads, do_updates=True):
        import torch

        self.name, self.torch, self.threads = name, torch, threads
        self.envs, self.num_actions, self.train_every, self.do_updates = envs, num_actions, train_every, do_updates
        torch.manual_seed(0)
        torch.set_num_threads(threads)
        self.online, self.target, _, self.update = make_torch_dqn(num_actions)
        n = envs.num_envs if hasattr(envs, "num_envs") else len(envs.envs)
        self.n = n
        self.size, self.batch_size = buffer_size, batch_size
        self.rb_obs = np.zeros((buffer_size, 4, 84, 84), np.uint8)
        self.rb_next = np.zeros((buffer_size, 4, 84, 84), np.uint8)
        self.rb_act = np.zeros(buffer_size, np.int64)
        self.rb_rew = np.zeros(buffer_size, np.float32)
        self.rb_done = np.zeros(buffer_size, np.float32)
        self.pos, self.full = 0, False
        self.rng = np.random.default_rng(0)
        self.obs, _ = envs.reset(seed=0)
        self.steps, self.updates_done = 0, 0
        self.epsilon = 1.0
        for _ in range(max(prefill // n, 1)):
            self.vector_step(learn=False)
        self.epsilon = 0.05

    def add(self, obs, next_obs, actions, rewards, dones):
        idx = (self.pos + np.arange(self.n)) % self.size
        self.rb_obs[idx], self.rb_next[idx] = obs, next_obs
        self.rb_act[idx], self.rb_rew[idx], self.rb_done[idx] = actions, rewards, dones
        self.pos = (self.pos + self.n) % self.size
        self.full = self.full or self.pos < self.n

    def sample(self):
        t = self.torch
        idx = self.rng.integers(0, self.size if self.full else self.pos, self.batch_size)
        return (t.from_numpy(self.rb_obs[idx]), t.from_numpy(self.rb_next[idx]), t.from_numpy(self.rb_act[idx]),
                t.from_numpy(self.rb_rew[idx]), t.from_numpy(GAMMA * (1.0 - self.rb_done[idx])))

    def vector_step(self, learn=True):
        t = self.torch
        with t.no_grad():
            q = self.online(t.from_numpy(self.obs).float() / 255.0)
        greedy = q.argmax(dim=1).numpy()
        explore = self.rng.random(self.n) < self.epsilon
        actions = np.where(explore, self.rng.integers(0, self.num_actions, self.n), greedy)
        next_obs, rewards, terminated, truncated, _ = self.envs.step(actions)
        self.add(self.obs, next_obs, actions, rewards, terminated)
        self.obs = next_obs
        self.steps += 1
        if learn and self.do_updates and self.steps % self.train_every == 0:
            self.update(*self.sample())
            self.updates_done += 1
            if self.updates_done % 1000 == 0:
                self.target.load_state_dict(self.online.state_dict())
            return 1
        return 0

    def chunk(self):
        self.torch.set_num_threads(self.threads)
        updates = 0
        for _ in range(self.train_every * 4):
            updates += self.vector_step()
        return self.train_every * 4 * self.n, updates


def timed_chunks(variant, updates: dict):
    """The variant as a harness system: one chunk, returning its agent steps (updates tallied)."""
    def call():
        steps, made = variant.chunk()
        updates[variant.name] = updates.get(variant.name, 0) + made
        return steps

    return call


def run_setting(args, train_every, envs, num_actions):
    chunk_steps = args.updates_per_chunk * train_every
    print(f"\n== train_every {train_every}: one update (batch {args.batch_size}) per {train_every} vector steps "
          f"= per {train_every * args.num_envs} transitions; jaxpong chunk_steps {chunk_steps}", flush=True)
    variants = []
    v = JaxpongVariant("jaxpong", args.num_envs, train_every, chunk_steps, args.buffer_size, args.batch_size)
    print(f"  jaxpong: {v.describe_warmup()}", flush=True)
    variants.append(v)
    for th in args.torch_threads:
        variants.append(CleanRLVariant(f"cleanrl-torch{th}t", envs, num_actions, train_every, args.buffer_size, args.batch_size,
                                       args.prefill, th))
    if not args.no_before:
        v = JaxpongVariant("jaxpong patch-conv", args.num_envs, train_every, chunk_steps, args.buffer_size, args.batch_size,
                           network=functools.partial(NatureQNetwork, convs=LAYER_MIXES["patch"]))
        print(f"  jaxpong patch-conv: {v.describe_warmup()}", flush=True)
        variants.append(v)
    v = JaxpongVariant("jaxpong dueling", args.num_envs, train_every, chunk_steps, args.buffer_size, args.batch_size, dueling=True)
    print(f"  jaxpong dueling: {v.describe_warmup()}", flush=True)
    variants.append(v)
    if args.ema_decay:
        v = JaxpongVariant("jaxpong dueling ema", args.num_envs, train_every, chunk_steps, args.buffer_size, args.batch_size,
                           dueling=True, ema_decay=args.ema_decay)
        print(f"  jaxpong dueling ema (--ema-decay {args.ema_decay}): {v.describe_warmup()}", flush=True)
        variants.append(v)
    if not args.no_breakdown:
        v = JaxpongVariant("jaxpong no-update", args.num_envs, train_every, chunk_steps, args.buffer_size, args.batch_size,
                           learning_starts=10**9)
        print(f"  jaxpong no-update: {v.describe_warmup()}", flush=True)
        variants.append(v)
        variants.append(CleanRLVariant("cleanrl no-update", envs, num_actions, train_every, args.buffer_size, args.batch_size,
                                       args.prefill, 1, do_updates=False))
    results = {}
    for r in range(args.rounds):
        updates = {}
        round_samples = harness.interleave({v.name: timed_chunks(v, updates) for v in variants}, 1,
                                           block_s=args.block_s, warm_up=False, report=None)
        for name, (x,) in round_samples.items():
            results.setdefault(name, []).append({"sps": x.rate, "steps": x.units, "updates": updates.get(name, 0),
                                                 "own": x.cores, "other": x.other})
        print(f"  round {r + 1}/{args.rounds}: " + "  ".join(f"{n} {res[-1]['sps']:.0f}" for n, res in results.items()), flush=True)
    torch_names = [v.name for v in variants if v.name.startswith("cleanrl-torch")]
    ref = [max(results[n][r]["sps"] for n in torch_names) for r in range(args.rounds)]
    rows = {}
    for name, res in results.items():
        steps, updates = sum(x["steps"] for x in res), sum(x["updates"] for x in res)
        rows[name] = {"sps": statistics.median(x["sps"] for x in res), "best": max(x["sps"] for x in res),
                      "vs_cleanrl": statistics.median(x["sps"] / y for x, y in zip(res, ref)),
                      "transitions_per_update": steps / updates if updates else float("inf"),
                      "own": statistics.mean(x["own"] for x in res), "other": statistics.mean(x["other"] for x in res)}
    print(f"\n  {'variant':20s} {'steps/s':>8s} {'best':>8s} {'x cleanrl':>9s} {'trans/upd':>9s} {'cores':>5s} {'other':>5s}")
    for name, row in rows.items():
        print(f"  {name:20s} {row['sps']:8.0f} {row['best']:8.0f} {row['vs_cleanrl']:9.2f} "
              f"{row['transitions_per_update']:9.1f} {row['own']:5.2f} {row['other']:5.2f}")
    ratio = rows["jaxpong"]["vs_cleanrl"]
    print(f"  (steps/s = agent steps/s, median over rounds; x cleanrl = median per-round ratio to the faster of "
          f"{', '.join(torch_names)}; trans/upd = transitions per update actually made)")
    print(f"  train_every {train_every}: jaxpong {rows['jaxpong']['sps']:.0f} steps/s, CleanRL-style "
          f"{statistics.median(ref):.0f} steps/s, ratio jaxpong/cleanrl: {ratio:.2f}", flush=True)
    return rows, ratio


def main():
    args = ARGS
    try:
        import torch
    except ModuleNotFoundError:
        sys.exit("train_sps.py times CleanRL's PyTorch DQN as the reference beside jaxpong, so it needs torch: "
                 "pip install torch --index-url https://download.pytorch.org/whl/cpu")

    facts = {"nproc": os.cpu_count(), "cpu": cpu_model(), "python": platform.python_version(), "jax": jax.__version__,
             "torch": torch.__version__, "XLA_FLAGS": os.environ.get("XLA_FLAGS", "")}
    envs, num_actions, kind = make_envs(args.num_envs, not args.no_envpool)
    facts["cleanrl_env"] = kind
    print("machine:", facts)
    print(f"{args.num_envs} envs, buffer {args.buffer_size} transitions, rounds {args.rounds} x ~{args.block_s} s per variant, "
          f"torch threads {args.torch_threads}")
    summary = []
    for te in args.train_every:
        rows, ratio = run_setting(args, te, envs, num_actions)
        summary.append((te, rows["jaxpong"]["sps"], max(r["sps"] for n, r in rows.items() if n.startswith("cleanrl-torch")), ratio))
    print(f"\n{'train_every':>11s} {'trans/update':>12s} {'jaxpong sps':>11s} {'cleanrl sps':>11s} {'ratio':>6s}")
    for te, j, c, r in summary:
        print(f"{te:11d} {te * args.num_envs:12d} {j:11.0f} {c:11.0f} {r:6.2f}")
    print(f"ratio jaxpong/cleanrl: {summary[0][3]:.2f}")


if __name__ == "__main__":
    main()
