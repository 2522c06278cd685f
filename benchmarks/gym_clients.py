"""Steps/s of jaxpong through unchanged gymnasium clients, beside ale-py in the same run.

A user who swaps ale-py for jaxpong keeps their client; what they see is the speed of the client's
pipeline. Measured side by side, with the same random actions, in interleaved rounds (one timed run of
every system per round, so that other processes' load hits them alike):

- **SB3**: Stable-Baselines3's ``make_atari_env(id, n_envs=1, seed=0)`` (``AtariWrapper`` defaults:
  30 no-op starts, max-and-skip 4, fire reset, episodic life, 84x84 grayscale ``WarpFrame``, clipped
  rewards, in a ``DummyVecEnv`` with ``Monitor``) and ``VecFrameStack(n_stack=4)``, as its docs train
  on Atari; ``PongNoFrameskip-v4`` against ``jaxpong/PongNoFrameskip-v4``. Agent steps/s.
- **AtariPreprocessing**: gymnasium's ``AtariPreprocessing`` defaults over the same two ids (its
  frames come from ``env.unwrapped.ale.getScreenGrayscale``). Agent steps/s.
- **vector**: ``gymnasium.make_vec("jaxpong/<id>", num_envs=8)`` against
  ``SyncVectorEnv([gym.make("<ale id>")] * 8, autoreset_mode=SAME_STEP)``, for ``PongNoFrameskip-v4``
  and ``Pong-v5`` (frameskip 4, sticky actions 0.25). Env steps/s (8 per vector step).

After the table, where one ``PongNoFrameskip-v4`` step goes (the unwrapped envs, interleaved in
the same way): ale-py's ``AtariEnv.step``, jaxpong's ``JaxPongEnv.step``, and the two compiled calls
inside the latter on their own: advancing the game (one frame of logic, results fetched) and drawing
the screen (``render.render``, fetched), the rest of the step being host work.

Episodes that end are reset as the client does (SB3's VecEnv and the vector envs by themselves, the
AtariPreprocessing loop by calling ``reset``), so resets are inside the timed runs. steps/s is the best
run, the median in brackets; the ratio is jaxpong's over ALE's, best over best and median over
median. ``cores``: CPU time of this process per wall second during the best run; ``other``: the CPU
time other processes took meanwhile, in cores.

    PYTHONPATH=. python benchmarks/gym_clients.py            # full run: ~70 s on 2 cores
    PYTHONPATH=. python benchmarks/gym_clients.py --quick    # smoke run, ~25 s
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time

import env.gym as jaxpong_gym  # its first env switches JAX to inline CPU dispatch (nothing ran JAX before)
import ale_py
import gymnasium as gym
import numpy as np

from machine import LoadClock, cpu_model, git_rev

gym.register_envs(ale_py)
gym.register_envs(jaxpong_gym)


def sb3_pipeline(env_id):
    from stable_baselines3.common.env_util import make_atari_env
    from stable_baselines3.common.vec_env import VecFrameStack

    venv = VecFrameStack(make_atari_env(env_id, n_envs=1, seed=0), n_stack=4)
    venv.reset()
    n = venv.action_space.n

    def run(steps, rng):
        actions = rng.integers(0, n, (steps, 1))
        for a in actions:
            venv.step(a)

    return run, 1


def preprocessing_pipeline(env_id):
    env = gym.wrappers.AtariPreprocessing(gym.make(env_id))
    env.reset(seed=0)
    n = env.action_space.n

    def run(steps, rng):
        for a in rng.integers(0, n, steps):
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()

    return run, 1


def vector_jaxpong(env_id, num_envs):
    envs = gym.make_vec(env_id, num_envs=num_envs)
    return _vector_run(envs)


def vector_ale(env_id, num_envs):
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(env_id)] * num_envs,
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    return _vector_run(envs)


def _vector_run(envs):
    envs.reset(seed=0)
    n, num_envs = envs.single_action_space.n, envs.num_envs

    def run(steps, rng):
        for a in rng.integers(0, n, (steps, num_envs)):
            envs.step(a)

    return run, num_envs


def step_breakdown(rounds, calls=500):
    """Microseconds per call (best and median over rounds) of a PongNoFrameskip-v4 step and its parts."""
    ale = gym.make("PongNoFrameskip-v4").unwrapped
    ours = jaxpong_gym.JaxPongEnv("PongNoFrameskip-v4")
    fns, action = ours._fns, ours._actions[2]
    rng = np.random.default_rng(0)
    ale.reset(seed=0)
    ours.reset(seed=0)

    def ale_step():
        if ale.step(int(rng.integers(6)))[2]:
            ale.reset()

    def ours_step():
        if ours.step(int(rng.integers(6)))[2]:
            ours.reset()

    def advance():  # one frame of logic on a copy of the carry (the env's own state is not touched)
        np.asarray(fns._step(ours._vec, ours._big, action, *ours._params)[3])

    def draw():
        np.asarray(fns.rgb(ours._vec, ours._big))

    parts = [("ale-py AtariEnv.step", ale_step), ("jaxpong JaxPongEnv.step", ours_step),
             ("  jitted call: advance (logic)", advance), ("  jitted call: draw (render.render)", draw)]
    for _, f in parts:
        for _ in range(20):
            f()
    times = {name: [] for name, _ in parts}
    for _ in range(rounds):
        for name, f in parts:
            t = time.perf_counter()
            for _ in range(calls):
                f()
            times[name].append((time.perf_counter() - t) / calls * 1e6)
    return [(name, min(v), statistics.median(v)) for name, v in times.items()]


def groups(quick):
    """(title, steps per run, [(system name, builder)]), ALE first in each group."""
    n = 8
    sb3 = []
    try:
        import stable_baselines3  # noqa: F401

        sb3 = [("SB3 AtariWrapper + VecFrameStack(4), 1 env", 300 if quick else 1500, [
            ("ale-py PongNoFrameskip-v4", lambda: sb3_pipeline("PongNoFrameskip-v4")),
            ("jaxpong/PongNoFrameskip-v4", lambda: sb3_pipeline("jaxpong/PongNoFrameskip-v4")),
        ])]
    except ImportError:
        print("stable-baselines3 is not installed: its rows are skipped (pip install -e '.[test]')")
    return sb3 + [
        ("gymnasium AtariPreprocessing, 1 env", 300 if quick else 1500, [
            ("ale-py PongNoFrameskip-v4", lambda: preprocessing_pipeline("PongNoFrameskip-v4")),
            ("jaxpong/PongNoFrameskip-v4", lambda: preprocessing_pipeline("jaxpong/PongNoFrameskip-v4")),
        ]),
        (f"vector, {n} envs, PongNoFrameskip-v4", 300 if quick else 1500, [
            (f"ALE SyncVectorEnv x{n}", lambda: vector_ale("PongNoFrameskip-v4", n)),
            (f"jaxpong make_vec(num_envs={n})", lambda: vector_jaxpong("jaxpong/PongNoFrameskip-v4", n)),
        ]),
        (f"vector, {n} envs, Pong-v5 (frameskip 4, sticky 0.25)", 100 if quick else 500, [
            (f"ALE SyncVectorEnv x{n}", lambda: vector_ale("ALE/Pong-v5", n)),
            (f"jaxpong make_vec(num_envs={n})", lambda: vector_jaxpong("jaxpong/Pong-v5", n)),
        ]),
    ]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer, shorter rounds (a smoke run)")
    parser.add_argument("--rounds", type=int, default=None, help="interleaved timed rounds (default 5, quick 2)")
    args = parser.parse_args()
    rounds = args.rounds or (2 if args.quick else 5)
    import jax
    import torch

    print(f"machine: {cpu_model()}, {platform.python_version()}, jax {jax.__version__}, gymnasium "
          f"{gym.__version__}, ale-py {ale_py.__version__}, torch {torch.__version__}, jaxpong at "
          f"{git_rev(('env/gym.py', 'jaxpong/render.py', 'jaxpong/wrappers.py', 'jaxpong/game.py'))}")
    rows = []
    for title, steps, systems in groups(args.quick):
        built = []
        for name, build in systems:
            t = time.perf_counter()
            run, per_step = build()
            run(20, np.random.default_rng(1))  # warm up (and compile)
            built.append((name, run, per_step, time.perf_counter() - t))
        runs = {name: [] for name, *_ in built}
        for r in range(rounds):
            for name, run, per_step, _ in built:
                clock = LoadClock()
                run(steps, np.random.default_rng(100 + r))
                wall, own, other = clock.read()
                runs[name].append((steps * per_step / wall, own, other))
        base = None
        for name, _, _, setup in built:
            best = max(runs[name])
            median = statistics.median(x[0] for x in runs[name])
            base = base or (best[0], median)
            rows.append((title, name, best[0], median, best[0] / base[0], median / base[1], setup, best[1], best[2]))
        print(f"done: {title}", file=sys.stderr)
    header = (f"{'pipeline':54s} | {'system':30s} | {'steps/s':>8s} | {'(median)':>8s} | {'x ALE':>5s} | "
              f"{'(median)':>8s} | {'setup s':>7s} | {'cores':>5s} | {'other':>5s}")
    print(header)
    print("-" * len(header))
    for title, name, best, median, ratio, mratio, setup, own, other in rows:
        print(f"{title:54s} | {name:30s} | {best:8.0f} | {median:8.0f} | {ratio:5.2f} | {mratio:8.2f} | "
              f"{setup:7.1f} | {own:5.2f} | {other:5.2f}")
    clock = LoadClock()
    parts = step_breakdown(rounds)
    _, _, other = clock.read()
    print(f"\nWhere a PongNoFrameskip-v4 step goes (us per call, best of {rounds} rounds; other {other:.2f} cores)")
    for name, best, median in parts:
        print(f"{name:38s} | {best:7.1f} | (median {median:7.1f})")


if __name__ == "__main__":
    main()
