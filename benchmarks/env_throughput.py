"""Agent steps/s of the DQN pipeline: jaxpong (vmap + lax.scan) against EnvPool and gymnasium.

All in one run, on one machine, with the same settings: frame skip 4 (max-pool of the last two
frames), 30 no-op starts, grayscale, 84x84 INTER_AREA resize, a stack of 4, no sticky actions, no
episodic life, no reward clipping, a 108,000-frame (27,000-step) cap. One agent step is 4 emulator
frames, so frames/s = 4 x steps/s.

1. jaxpong ``PongDQN-v0`` (``jaxpong.make``: the paper's pipeline, 3 actions, playfield crop, reward
   shaping) and ``AtariPreprocessing(AtariEnv(frameskip=1), noop_max=30)`` + ``FrameStackObservation
   (4)`` with ``AtariParams(repeat_action_probability=0)`` (gymnasium's AtariPreprocessing defaults,
   6 actions, no crop, no shaping), each under ``jaxpong.vector.VectorEnv(env, N)`` (same-step
   auto-reset). One compiled call runs ``T`` agent steps in a ``jax.lax.scan``; uniform random
   actions are drawn inside the scan from a PRNG key; every observation byte is consumed (each
   step's ``uint8[N, 4, 84, 84]`` batch is carried to the next iteration, so it is materialised as a
   learner would receive it, and read whole there by ``harness.consume``) and so is every reward (a
   float32 sum), both accumulated in the carry and returned. The env state carries over from call to call, so episode
   ends and their auto-resets happen inside the timed calls as they do in training.
   Compile time (``jit(...).lower(...).compile()``) is reported separately and the first call is a
   warm-up; then ``--repeats`` timed calls (``jax.block_until_ready``).
2. EnvPool ``Pong-v5`` (``env_type="gymnasium"``, ``batch_size = num_envs`` = sync mode,
   ``use_fire_reset=False`` as gymnasium has no fire reset) with the same settings, random actions
   from numpy (drawn before the timed loop), a plain ``env.step(actions)`` loop. Same N list (and
   always N = 8, the reference). If EnvPool cannot be imported the script says why and goes on
   without it.
3. gymnasium ``SyncVectorEnv`` of ``AtariPreprocessing(gym.make("PongNoFrameskip-v4"))`` +
   ``FrameStackObservation(4)``, N = ``--gym-num-envs`` (default 8); ``--gym-async`` adds
   ``AsyncVectorEnv``.

For each N every system is set up and warmed up once, then timed in ``--repeats`` interleaved
rounds (one run of each per round), so that contention from other processes hits all alike.
steps/s is the BEST of a system's runs; the median is printed beside it.

Then (unless ``--no-profile``) a breakdown of where jaxpong's time goes, at one N
(``--profile-num-envs``): each component of the step timed on its own in the same scan harness.

Every timed run also reports ``cores`` (CPU time this process used / wall) and ``other`` (CPU
time the rest of the machine used / wall, from /proc/stat): on a shared machine contention, not the
code, is what makes runs differ.

    PYTHONPATH=. python benchmarks/env_throughput.py            # full run
    PYTHONPATH=. python benchmarks/env_throughput.py --quick    # smoke run, < 1 minute
    PYTHONPATH=. python benchmarks/env_throughput.py --num-envs 8 256 --steps 128 --no-gym
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxpong
from jaxpong.vector import VectorEnv
from jaxpong.wrappers import AtariEnv, AtariParams, AtariPreprocessing, FrameStackObservation
import op_trace
from harness import consume, interleave, summary
from machine import cpu_model, git_rev

DEFAULT_NUM_ENVS = (8, 64, 256, 1024)
# the sources whose digest the report prints beside the git revision
JAXPONG_SOURCES = ("wrappers.py", "render.py", "pooled.py", "resize.py", "vector.py", "game.py", "env.py")
FRAMES_PER_STEP = 4
REFERENCE_N = 8
BRIEF_ENVPOOL_REFERENCE = 4400.0  # EnvPool Pong-v5, 8 envs, steps/s, as quoted in the brief

ENVPOOL_KWARGS = dict(
    env_type="gymnasium",
    frame_skip=4,
    repeat_action_probability=0.0,
    noop_max=30,
    img_height=84,
    img_width=84,
    stack_num=4,
    gray_scale=True,
    episodic_life=False,
    reward_clip=False,
    use_fire_reset=False,
    use_inter_area_resize=True,
    max_episode_steps=27_000,
)


# --------------------------------------------------------------------------------------------------
# jaxpong
# --------------------------------------------------------------------------------------------------


def jax_envs():
    """name -> (env, params) of the two jaxpong pipelines."""
    dqn, dqn_params = jaxpong.make("PongDQN-v0")
    gym_like = FrameStackObservation(AtariPreprocessing(AtariEnv(frameskip=1), noop_max=30), 4)
    return {
        "PongDQN-v0": (dqn, dqn_params),
        "AtariPrep+Stack4": (gym_like, AtariParams(repeat_action_probability=0.0)),
    }


def make_vector_rollout(env, params, num_envs: int, num_steps: int, chunk: int | None = None):
    """``rollout(key, state) -> (state, obs_checksum, reward_sum, episodes)``: ``num_steps`` agent
    steps of ``VectorEnv(env, num_envs, chunk=chunk)`` in one ``lax.scan``."""
    venv = VectorEnv(env, num_envs, chunk=chunk)

    def body(carry, _):
        key, state, obs, obs_sum, reward_sum, episodes = carry
        obs_sum = obs_sum + consume(obs)  # the last step's batch, read whole from the loop's buffer
        key, k_act, k_step = jax.random.split(key, 3)
        actions = jax.random.randint(k_act, (num_envs,), 0, env.num_actions, dtype=jnp.int32)
        obs, state, reward, terminated, truncated, info = venv.transition(k_step, state, actions, params)
        reward_sum = reward_sum + jnp.sum(reward)
        episodes = episodes + jnp.sum(info["done"], dtype=jnp.int32)
        return (key, state, obs, obs_sum, reward_sum, episodes), None

    def rollout(key, state):
        obs = jnp.zeros((num_envs,) + tuple(env.observation_shape), env.observation_dtype)
        carry = (key, state, obs, jnp.uint32(0), jnp.float32(0), jnp.int32(0))
        (_, state, obs, obs_sum, reward_sum, episodes), _ = jax.lax.scan(body, carry, None, length=num_steps)
        return state, obs_sum + consume(obs), reward_sum, episodes

    return venv, rollout


class JaxRunner:
    """One compiled ``VectorEnv`` rollout of ``num_steps`` steps; ``run()`` times one call, the env
    state carrying over from call to call."""

    def __init__(self, env, params, num_envs: int, num_steps: int, seed: int = 0, chunk: int | None = None):
        venv, rollout = make_vector_rollout(env, params, num_envs, num_steps, chunk)
        _, self.state = jax.block_until_ready(jax.jit(venv.initial)(jax.random.key(seed), params))
        t0 = time.perf_counter()
        self.compiled = jax.jit(rollout, donate_argnums=1).lower(jax.random.key(0), self.state).compile()
        self.compile_s = time.perf_counter() - t0
        self.steps = num_envs * num_steps
        self.steps_per_env = num_steps
        self.calls = seed + 1
        self.episodes = 0
        self.checksum = 0

    def _call(self):
        key = jax.random.key(self.calls)
        self.calls += 1
        return jax.block_until_ready(self.compiled(key, self.state))

    def run(self):
        self.state, obs_sum, _, eps = self._call()
        self.episodes += int(eps)
        self.checksum = (self.checksum + int(obs_sum)) & 0xFFFFFFFF
        return self.steps

    def close(self):
        self.state = self.compiled = None


def default_steps(num_envs: int, total: int, cap: int = 256) -> int:
    """Agent steps per env per call: ``cap`` (256), fewer for large N so that one call runs about
    ``total`` steps in all (at least 16 per env)."""
    return max(min(cap, total // num_envs), 16)


# --------------------------------------------------------------------------------------------------
# EnvPool
# --------------------------------------------------------------------------------------------------


def import_envpool():
    """``(module, None)`` or ``(None, reason)``."""
    try:
        import envpool  # noqa: F401
    except Exception as e:  # ImportError, or a broken binary (OSError, RuntimeError...)
        reason = f"{type(e).__name__}: {e}"
        if isinstance(e, ModuleNotFoundError):
            reason += (" (pip install envpool; note envpool 1.2.6+ requires Python >= 3.12, "
                       "1.2.5 is the last release with cp311 wheels)")
        return None, reason
    return envpool, None


class EnvPoolRunner:
    """EnvPool Pong-v5, sync mode; ``run()`` times ``num_steps`` steps of random actions."""

    def __init__(self, envpool, num_envs: int, num_steps: int, num_threads: int, seed: int = 0):
        self.env = envpool.make("Pong-v5", num_envs=num_envs, batch_size=num_envs, num_threads=num_threads,
                                seed=seed, **ENVPOOL_KWARGS)
        obs, _ = self.env.reset()
        assert obs.shape == (num_envs, 4, 84, 84) and obs.dtype == np.uint8, (obs.shape, obs.dtype)
        self.num_envs, self.num_steps, self.num_threads = num_envs, num_steps, num_threads
        self.n_act = int(self.env.action_space.n)
        self.rng = np.random.default_rng(seed)
        self.steps = num_envs * num_steps
        self.steps_per_env = num_steps
        self.episodes = 0

    def _loop(self, actions):
        episodes = 0
        for a in actions:
            obs, r, terminated, truncated, _ = self.env.step(a)
            episodes += int(np.count_nonzero(terminated | truncated))
        return episodes, int(obs[:, -1].sum())  # obs is host memory already: touch the newest frames

    def run(self):
        # Random actions cost EnvPool's side well under 1% of a step.
        actions = self.rng.integers(0, self.n_act, size=(self.num_steps, self.num_envs), dtype=np.int32)
        self.episodes += self._loop(actions)[0]
        return self.steps

    def close(self):
        self.env.close()


# --------------------------------------------------------------------------------------------------
# gymnasium
# --------------------------------------------------------------------------------------------------


def _gym_factory():
    import gymnasium as gym
    import ale_py
    from gymnasium.wrappers import AtariPreprocessing as GymAtariPreprocessing
    from gymnasium.wrappers import FrameStackObservation as GymFrameStack

    gym.register_envs(ale_py)
    # PongNoFrameskip-v4: frameskip 1, repeat_action_probability 0; AtariPreprocessing's defaults:
    # noop_max 30, frame_skip 4 (max of the last 2), 84x84, grayscale, INTER_AREA.
    return GymFrameStack(GymAtariPreprocessing(gym.make("PongNoFrameskip-v4"), noop_max=30), 4)


class GymRunner:
    """gymnasium Sync/AsyncVectorEnv; ``run()`` times ``num_steps`` steps of random actions."""

    def __init__(self, num_envs: int, num_steps: int, asynchronous: bool, seed: int = 0):
        import gymnasium as gym

        cls = gym.vector.AsyncVectorEnv if asynchronous else gym.vector.SyncVectorEnv
        self.env = cls([_gym_factory] * num_envs)
        self.env.reset(seed=seed)
        self.num_envs, self.num_steps = num_envs, num_steps
        self.n_act = int(self.env.single_action_space.n)
        self.rng = np.random.default_rng(seed)
        self.steps = num_envs * num_steps
        self.steps_per_env = num_steps
        self.episodes = 0

    def _loop(self, actions):
        episodes = 0
        for a in actions:
            obs, r, terminated, truncated, _ = self.env.step(a)
            episodes += int(np.count_nonzero(terminated | truncated))
        return episodes

    def run(self):
        actions = self.rng.integers(0, self.n_act, size=(self.num_steps, self.num_envs))
        self.episodes += self._loop(actions)
        return self.steps

    def close(self):
        self.env.close()


# --------------------------------------------------------------------------------------------------
# profile: where a jaxpong step's time goes
# --------------------------------------------------------------------------------------------------


def _scan_harness(step, init, num_steps: int):
    """jit(``run(key, carry)``): ``num_steps`` iterations of ``carry, out = step(key_i, carry, i)``,
    every output read whole (harness.consume)."""

    def run(key, carry):
        def body(c, i):
            key, carry, acc = c
            key, sub = jax.random.split(key)
            carry, out = step(sub, carry, i)
            out = jax.lax.optimization_barrier(out)
            for leaf in jax.tree_util.tree_leaves(out):
                acc = acc + consume(leaf)
            return (key, carry, acc), None

        (key, carry, acc), _ = jax.lax.scan(body, (key, carry, jnp.uint32(0)), jnp.arange(num_steps))
        return carry, acc

    return jax.jit(run), init


def _time_component(step, init, num_envs: int, num_steps: int, repeats: int) -> dict:
    run, carry = _scan_harness(step, init, num_steps)
    t0 = time.perf_counter()
    compiled = run.lower(jax.random.key(0), carry).compile()
    compile_s = time.perf_counter() - t0
    carry, _ = jax.block_until_ready(compiled(jax.random.key(1), carry))
    walls = []
    for r in range(repeats):
        t0 = time.perf_counter()
        carry, _ = jax.block_until_ready(compiled(jax.random.key(2 + r), carry))
        walls.append(time.perf_counter() - t0)
    best = min(walls)
    return {"us_per_step": best / (num_envs * num_steps) * 1e6, "compile_s": compile_s,
            "sps": num_envs * num_steps / best}


def profile_components(num_envs: int, num_steps: int, repeats: int):
    """Rows ``(name, description, result)``, per env-step in microseconds: the game logic alone, the
    full VectorEnv step (building the reset table, once per run, is printed). The
    observation's parts are taken from the trace, where they are fused as in the pipeline."""
    dqn, params = jaxpong.make("PongDQN-v0")
    stack_env = dqn  # FrameStackObservation
    shaping = stack_env.env  # RewardShaping
    subset = shaping.env  # ActionSubset
    prep = subset.env  # AtariPreprocessing (with crop)
    atari = prep.env  # AtariEnv(frameskip=1)
    n = num_envs
    v = jax.vmap
    keys_of = lambda k: jax.random.split(k, n)  # noqa: E731

    _, inner0 = jax.jit(v(lambda k: prep.initial(k, params)))(keys_of(jax.random.key(3)))
    atari0 = inner0.inner
    rows = []

    def actions(key, k=6):
        return jax.random.randint(key, (n,), 0, k, dtype=jnp.int32)

    # 1. game logic: 4 emulator frames per agent step, nothing drawn.
    def logic(key, st, i):
        k_a, k_s = jax.random.split(key)
        a = actions(k_a)

        def four(s, a, k):
            for kk in jax.random.split(k, FRAMES_PER_STEP):
                s, *_ = atari.step_state(kk, s, a, params)
            return s

        st = v(four)(st, a, keys_of(k_s))
        return st, st.game.player_y + st.game.ball_x

    rows.append(("logic x4", "4 frames of game logic (AtariEnv.step_state), no drawing",
                 _time_component(logic, atari0, n, num_steps, repeats)))

    # 2. VectorEnv: the full step with same-step auto-reset (the headline), and one reset of all N.
    venv = VectorEnv(dqn, n)
    _, vstate = jax.jit(venv.initial)(jax.random.key(6), params)

    def vector_step(key, st, i):
        k_a, k_s = jax.random.split(key)
        obs, st, r, *_ = venv.transition(k_s, st, actions(k_a, 3), params)
        return st, (obs, r)

    rows.append(("VectorEnv(PongDQN).transition", "+ same-step auto-reset (headline pipeline)",
                 _time_component(vector_step, vstate, n, num_steps, repeats)))

    table_fn = jax.jit(dqn.reset_table)
    t0 = time.perf_counter()
    jax.block_until_ready(table_fn(params))
    compile_and_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(table_fn(params))
    build = time.perf_counter() - t0
    print(f"PongDQN-v0 reset_table (all 30 no-op resets, built once per run by VectorEnv.initial): "
          f"{build * 1e3:.1f} ms, {compile_and_build:.2f} s with its compile")
    return rows


TRACE_CATEGORIES = (  # (category, substrings of the op's source), first match wins
    ("loop/cond thunks (frame-skip scan, reset loop)", ("while (", "cond (")),
    ("sparse resize: windows drawn and resized (pooled.py, resize.py)", ("pooled.py", "resize.py", "render.py")),
    ("frame stack", ("FrameStackObservation",)),
    ("benchmark's obs consumer", ("harness.py",)),
    ("auto-reset from the table, state selects (vector.py, core.py, tree.py)", ("vector.py", "core.py", "tree.py")),
    ("game logic (game.py, env.py, shaping, frame-skip selects)", ("game.py", "env.py", "shaping.py", "wrappers.py")),
)


def trace_categories(rows):
    """``{category: seconds}`` over trace rows (see ``TRACE_CATEGORIES``; the rest is 'other ops')."""
    return op_trace.by_category(rows, TRACE_CATEGORIES)


def trace_profile(env, params, num_envs: int, num_steps: int, top: int | None = None):
    """Per-HLO-op time of one compiled VectorEnv rollout call (``op_trace.op_times``)."""
    venv, rollout = make_vector_rollout(env, params, num_envs, num_steps)
    _, state = jax.jit(venv.initial)(jax.random.key(0), params)
    compiled = jax.jit(rollout).lower(jax.random.key(0), state).compile()
    state, *_ = jax.block_until_ready(compiled(jax.random.key(1), state))
    wall, rows, _ = op_trace.op_times(compiled, jax.random.key(2), state, top=top)
    return wall, rows


# --------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------


def _ratio(x, ref):
    return f"{x / ref:7.2f}" if ref else f"{'-':>7}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--num-envs", type=int, nargs="+", default=None,
                    help=f"batch sizes N for jaxpong and EnvPool (default {' '.join(map(str, DEFAULT_NUM_ENVS))})")
    ap.add_argument("--steps", type=int, default=None,
                    help="jaxpong agent steps per env per compiled call (scan length T); default 256, "
                         "fewer for large N so a call is about --total-steps steps (at least 16)")
    ap.add_argument("--total-steps", type=int, default=65536,
                    help="jaxpong steps per call summed over envs, when --steps is not given (default 65536)")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls / runs per configuration (default 3)")
    ap.add_argument("--envpool-total-steps", type=int, default=16384,
                    help="EnvPool steps per timed run summed over envs (default 16384, at least 64 per env)")
    ap.add_argument("--envpool-threads", type=int, default=None,
                    help="EnvPool num_threads (default min(N, nproc))")
    ap.add_argument("--gym-num-envs", type=int, nargs="+", default=[8], help="gymnasium vector env sizes (default 8)")
    ap.add_argument("--gym-steps", type=int, default=300, help="gymnasium steps per env per timed run (default 300)")
    ap.add_argument("--gym-async", action="store_true", help="also gymnasium AsyncVectorEnv")
    ap.add_argument("--profile-num-envs", type=int, default=256, help="N of the component breakdown (default 256)")
    ap.add_argument("--profile-steps", type=int, default=64, help="steps per call in the breakdown (default 64)")
    ap.add_argument("--chunk", type=int, default=None,
                    help="also time PongDQN-v0 with VectorEnv(chunk=...) where N is larger")
    ap.add_argument("--no-jax", action="store_true")
    ap.add_argument("--no-envpool", action="store_true")
    ap.add_argument("--no-gym", action="store_true")
    ap.add_argument("--no-profile", action="store_true", help="skip the component breakdown")
    ap.add_argument("--only", choices=list(jax_envs()), default=None, help="one jaxpong env only")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run (< 1 minute): N = 8; 32 steps per call; 2 repeats; short "
                         "EnvPool/gymnasium runs; no profile")
    args = ap.parse_args(argv)

    if args.quick:
        num_envs = args.num_envs or [8]
        args.steps = args.steps or 32
        args.repeats = min(args.repeats, 2)
        args.envpool_total_steps = min(args.envpool_total_steps, 2048)
        args.gym_steps = min(args.gym_steps, 40)
        args.no_profile = True
    else:
        num_envs = args.num_envs or list(DEFAULT_NUM_ENVS)
    if min(num_envs) < 1 or args.repeats < 1 or (args.steps is not None and args.steps < 1):
        ap.error("--num-envs, --steps and --repeats must be >= 1")

    nproc = os.cpu_count() or 1
    dev = jax.devices()[0]
    print(f"jaxpong {git_rev(tuple(f'jaxpong/{n}' for n in JAXPONG_SOURCES))}")
    print(f"jax {jax.__version__} on {dev.platform} ({dev.device_kind}) | nproc {nproc} | CPU {cpu_model()} | "
          f"numpy {np.__version__}")
    print("steps/s = agent steps/s summed over envs (best of the timed runs, median in brackets); "
          f"frames/s = {FRAMES_PER_STEP} x steps/s; 'cores' = CPU cores this process used, 'other' = cores "
          "other processes kept busy meanwhile (contention)")

    envpool = None
    if not args.no_envpool:
        envpool, why = import_envpool()
        print()
        if envpool is None:
            print(f"EnvPool unavailable: {why}")
        else:
            print(f"EnvPool {envpool.__version__}: Pong-v5, sync (batch_size = num_envs), "
                  f"num_threads = {args.envpool_threads or 'min(N, nproc)'}, {ENVPOOL_KWARGS}")
    if not args.no_gym:
        import gymnasium
        import ale_py

        print(f"gymnasium {gymnasium.__version__} (ale-py {ale_py.__version__}): vector env of "
              f"AtariPreprocessing(PongNoFrameskip-v4, noop_max=30) + FrameStackObservation(4)")
    print()
    print("For each N all systems are set up (jaxpong compiled), warmed up once, then timed in "
          f"{args.repeats} interleaved rounds (one run of each system per round), so that contention "
          "hits them alike. jaxpong: VectorEnv(env, N), same-step auto-reset, T steps per compiled "
          "call (lax.scan). x EP@N = vs EnvPool at the same N; x EP@8 = vs EnvPool at N=8 (both "
          f"measured in this run, best vs best); x 4400 = vs the brief's EnvPool reference "
          f"({BRIEF_ENVPOOL_REFERENCE:,.0f} steps/s at N=8)")
    header = (f"{'system':<26} | {'N':>5} | {'steps/env':>9} | {'steps/s':>9} | {'(median)':>9} | "
              f"{'frames/s':>9} | {'x EP@N':>7} | {'x EP@8':>7} | {'x 4400':>7} | {'compile s':>9} | "
              f"{'cores':>5} | {'other':>5} | {'episodes':>8}")
    print(header)
    print("-" * len(header), flush=True)

    ep_list = sorted(set(num_envs) | {REFERENCE_N}) if envpool is not None else []
    all_n = sorted(set(num_envs) | set(ep_list) | (set() if args.no_gym else set(args.gym_num_envs)))
    ref8 = None
    for n in all_n:
        runners = []
        if n in ep_list:
            threads = args.envpool_threads or min(n, nproc)
            steps = max(args.envpool_total_steps // n, 16 if args.quick else 64)
            try:
                runners.append((f"EnvPool (threads={threads})", EnvPoolRunner(envpool, n, steps, threads)))
            except Exception as e:  # a broken binary on this machine: say so, go on
                print(f"EnvPool N={n} failed: {type(e).__name__}: {e}")
        if not args.no_gym and n in args.gym_num_envs:
            runners.append(("gymnasium SyncVectorEnv", GymRunner(n, args.gym_steps, False)))
            if args.gym_async:
                runners.append(("gymnasium AsyncVectorEnv", GymRunner(n, args.gym_steps, True)))
        if not args.no_jax and n in num_envs:
            for name, (env, params) in jax_envs().items():
                if args.only and name != args.only:
                    continue
                t = args.steps or default_steps(n, args.total_steps)
                runners.append((f"jaxpong {name}", JaxRunner(env, params, n, t)))
                if name == "PongDQN-v0" and args.chunk and n > args.chunk:
                    runners.append((f"jaxpong {name} chunk {args.chunk}",
                                    JaxRunner(env, params, n, t, chunk=args.chunk)))
        runs = interleave({name: r.run for name, r in runners}, args.repeats, report=None)
        results = {name: summary(runs[name]) for name, _ in runners}
        ep = next((results[name]["best"] for name, _ in runners if name.startswith("EnvPool")), None)
        if n == REFERENCE_N:
            ref8 = ep
        for name, r in runners:
            x = results[name]
            compile_s = f"{r.compile_s:>9.2f}" if hasattr(r, "compile_s") else f"{'-':>9}"
            print(f"{name:<26} | {n:>5} | {r.steps_per_env:>9} | {x['best']:>9.0f} | {x['median']:>9.0f} | "
                  f"{FRAMES_PER_STEP * x['best']:>9.0f} | {_ratio(x['best'], ep)} | "
                  f"{_ratio(x['best'], ref8)} | {_ratio(x['best'], BRIEF_ENVPOOL_REFERENCE)} | "
                  f"{compile_s} | {x['cores']:>5.2f} | {x['other']:>5.2f} | {r.episodes:>8}", flush=True)
            r.close()

    # ---- profile -------------------------------------------------------------------------------
    if not args.no_profile:
        n, t = args.profile_num_envs, args.profile_steps
        print()
        print(f"Where a PongDQN-v0 step's time goes, vmap N={n}, {t} steps per call, best of {args.repeats}; "
              f"us/step = microseconds per env-step (per env per agent step)")
        rows = profile_components(n, t, args.repeats)
        total = next(r for name, _, r in rows if name.startswith("VectorEnv(PongDQN)"))["us_per_step"]
        header = f"{'component':<32} | {'us/step':>8} | {'% of step':>9} | {'alone: steps/s':>14} | description"
        print(header)
        print("-" * len(header))
        for name, desc, r in rows:
            print(f"{name:<32} | {r['us_per_step']:>8.2f} | {100 * r['us_per_step'] / total:>8.0f}% | "
                  f"{r['sps']:>14.0f} | {desc}", flush=True)

        dqn, params = jax_envs()["PongDQN-v0"]
        wall, ops = trace_profile(dqn, params, n, t)
        print()
        cats = trace_categories(ops)
        busy = sum(cats.values())
        print(f"jax.profiler trace of one VectorEnv(PongDQN-v0) rollout call, N={n}, T={t}: {wall:.2f} s wall "
              f"({wall / (n * t) * 1e6:.1f} us/step), {busy:.2f} s inside XLA ops; by component:")
        header = f"{'component':<52} | {'us/step':>8} | {'% wall':>6}"
        print(header)
        print("-" * len(header))
        for cat, secs in sorted(cats.items(), key=lambda kv: -kv[1]):
            print(f"{cat:<52} | {secs / (n * t) * 1e6:>8.2f} | {100 * secs / wall:>5.1f}%")
        rest = max(wall - busy, 0.0)
        print(f"{'outside ops (loop control, dispatch, waits)':<52} | {rest / (n * t) * 1e6:>8.2f} | "
              f"{100 * rest / wall:>5.1f}%")
        ops = ops[:14]
        print()
        print("the most expensive XLA ops (per-thunk events); source = the line the op came from")
        header = f"{'HLO op':<34} | {'calls':>5} | {'us/step':>8} | {'% wall':>6} | source"
        print(header)
        print("-" * len(header))
        for name, calls, secs, src in ops:
            print(f"{name:<34} | {calls:>5} | {secs / (n * t) * 1e6:>8.2f} | {100 * secs / wall:>5.1f}% | {src}",
                  flush=True)


if __name__ == "__main__":
    main()
