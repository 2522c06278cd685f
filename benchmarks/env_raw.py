"""Raw frames/s of the jaxpong env (one emulator frame per step, RGB obs rendered every frame).

For each batch size N the env is ``vmap``-ed over N games inside one ``jax.lax.scan``:

* a fresh uniform random action in 0..5 per env per frame, drawn inside the scan from a PRNG key;
* the full ``jaxpong.env.step`` (game logic + the ``uint8[210, 160, 3]`` RGB render);
* envs whose episode ended (terminated or truncated) are reset to ``initial_state()`` with
  ``jnp.where`` on the state tree;
* every obs pixel is consumed: the frames go through ``lax.optimization_barrier`` (so they are
  materialised as the uint8 array ``env.step`` returns, and the consumer is not fused into the
  renderer), then the sum of the whole batch (as int32, wrapping) is added to a checksum in the
  carry, so XLA cannot drop the rendering. Obs are never stacked in the scan output (4096 envs x
  210x160x3 bytes is 413 MB per frame step).

Compile time (``jit(...).lower(...).compile()``) is reported separately, and so is the first call
(first execution of the compiled rollout). The steady state is then ``--repeats`` timed calls
(``jax.block_until_ready``), plus up to ``--max-extra-runs`` more while the fastest one was
contended: frames/s is the best of them, the median is printed beside it. The CPU time this process
and other processes used during the best call is printed too (``cores``, ``other``), because on a
shared machine contention, not the code, is what makes runs differ.

In the same run ALE's single-env speed is measured as the reference: gymnasium ``ALE/Pong-v5`` with
``frameskip=1, repeat_action_probability=0`` (RGB obs, i.e. ``getScreenRGB`` every frame) stepping
random actions, and a raw ``ale.act`` + ``ale.getScreenRGB`` loop.

    PYTHONPATH=. python benchmarks/env_raw.py            # full run (a few minutes on 2 CPU cores)
    PYTHONPATH=. python benchmarks/env_raw.py --quick    # smoke run, N = 1, 64, < 1 minute
    PYTHONPATH=. python benchmarks/env_raw.py --num-envs 1 256 --frames 512
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxpong import env
from jaxpong.state import initial_state
from machine import cpu_model, git_rev, timed

DEFAULT_NUM_ENVS = (1, 4, 16, 64, 256, 1024, 4096)


# --------------------------------------------------------------------------------------------------
# jaxpong
# --------------------------------------------------------------------------------------------------


def make_rollout(num_envs: int, num_frames: int, params, render: bool = True):
    """``rollout(key) -> (checksum, episodes_ended)`` over ``num_frames`` frames of ``num_envs`` envs.

    ``render=False`` (``--no-render``) runs only the game logic (``env.step_state``) and checksums
    the player's paddle instead of a frame: the cost of everything but drawing.
    """
    init = initial_state()

    def step_one(state, action):
        if render:
            obs, state, reward, terminated, truncated, _ = env.step(None, state, action, params)
        else:
            state, reward, terminated, truncated, _ = env.step_state(state, action, params)
            obs = state.player_y
        return obs, state, terminated | truncated

    batched_step = jax.vmap(step_one)

    def body(carry, _):
        key, state, checksum, episodes = carry
        key, sub = jax.random.split(key)
        actions = jax.random.randint(sub, (num_envs,), 0, env.NUM_ACTIONS, dtype=jnp.int32)
        obs, state, done = batched_step(state, actions)
        # The barrier makes XLA materialise the uint8 frames exactly as ``env.step`` returns them
        # (no fusing of the consumer into the renderer); then every pixel is read: a wrapping int32
        # sum of the whole (N, 210, 160, 3) batch, added to the carry.
        obs = jax.lax.optimization_barrier(obs)
        checksum = checksum + jnp.sum(obs, dtype=jnp.int32)
        # Auto-reset finished envs to the (constant) reset state.
        state = jax.tree_util.tree_map(lambda i, s: jnp.where(done, i, s), init, state)
        episodes = episodes + jnp.sum(done, dtype=jnp.int32)
        return (key, state, checksum, episodes), None

    def rollout(key):
        state = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs,)), init)
        carry = (key, state, jnp.int32(0), jnp.int32(0))
        (_, _, checksum, episodes), _ = jax.lax.scan(body, carry, None, length=num_frames)
        return checksum, episodes

    return rollout


def default_frames(num_envs: int, total: int) -> int:
    """Frames per env so that each N steps about ``total`` frames in all (at least 4 per env)."""
    return max(total // num_envs, 4)


# A run is "clean" when other processes kept fewer than this many cores busy during it.
CLEAN_OTHER_CORES = 0.25


def repeat_runs(run_once, repeats: int, max_extra: int):
    """``repeats`` timed runs of ``run_once() -> timed(...)``, then up to ``max_extra`` more while the
    fastest run so far was not clean (another process took CPU during it)."""
    runs = [run_once() for _ in range(repeats)]
    for _ in range(max_extra):
        if fastest(runs)[2] < CLEAN_OTHER_CORES:
            break
        runs.append(run_once())
    return runs


def fastest(runs):
    """The ``timed`` result with the shortest wall time."""
    return min(runs, key=lambda r: r[0])


def summarize(frames: int, runs):
    """frames/s of the best and the median run; cores used (own, other) during the best run."""
    walls = [r[0] for r in runs]
    _, own, other, _ = fastest(runs)
    return {
        "runs": len(runs),
        "fps_best": frames / min(walls),
        "fps_median": frames / statistics.median(walls),
        "own_cores": own,
        "other_cores": other,
        # frames per second of this process's CPU time, in the best run: less sensitive to
        # contention than wall-clock frames/s, and fair between 1-core ALE and multi-core XLA.
        "fps_per_cpu_s": frames / min(walls) / max(own, 1e-9),
    }


def bench_jax(num_envs: int, num_frames: int, repeats: int, max_extra: int, params,
              render: bool = True):
    rollout = make_rollout(num_envs, num_frames, params, render)
    t0 = time.perf_counter()
    compiled = jax.jit(rollout).lower(jax.random.key(0)).compile()
    compile_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    jax.block_until_ready(compiled(jax.random.key(1)))  # warm-up (first execution, allocations)
    first_s = time.perf_counter() - t0

    results = []

    def run_once():
        key = jax.random.key(2 + len(results))
        return timed(lambda: results.append(jax.block_until_ready(compiled(key))))

    runs = repeat_runs(run_once, repeats, max_extra)
    episodes = sum(int(ep) for _, ep in results)
    res = summarize(num_envs * num_frames, runs)
    res.update(num_envs=num_envs, frames_per_env=num_frames, compile_s=compile_s,
               first_s=first_s, episodes=episodes, checksum=int(results[-1][0]))
    return res


# --------------------------------------------------------------------------------------------------
# ALE reference (single env)
# --------------------------------------------------------------------------------------------------


def _make_ale_env(seed: int):
    import gymnasium as gym
    import ale_py

    gym.register_envs(ale_py)
    # obs_type="rgb" (the default): every step returns getScreenRGB's frame.
    e = gym.make("ALE/Pong-v5", frameskip=1, repeat_action_probability=0.0)
    e.reset(seed=seed)
    return e


def bench_ale_gym(num_frames: int, repeats: int, max_extra: int, seed: int = 0):
    """gymnasium ``ALE/Pong-v5`` (frameskip 1, no sticky actions), uniform random actions."""
    e = _make_ale_env(seed)
    rng = np.random.default_rng(seed)
    n_act = int(e.action_space.n)
    checksum = [0]

    def run():
        actions = rng.integers(0, n_act, size=num_frames)  # drawn outside the timed loop

        def loop():
            obs = None
            for a in actions:
                obs, _, terminated, truncated, _ = e.step(a)
                if terminated or truncated:
                    e.reset()
            checksum[0] += int(obs[100, 80, 0])

        return timed(loop)

    run()  # warm-up
    runs = repeat_runs(run, repeats, max_extra)
    e.close()
    return summarize(num_frames, runs)


def bench_ale_raw(num_frames: int, repeats: int, max_extra: int, seed: int = 0):
    """Bare ``ale.act(a)`` + ``ale.getScreenRGB(buf)`` loop on the same emulator, reset on game over."""
    e = _make_ale_env(seed)
    ale = e.unwrapped.ale
    action_set = list(e.unwrapped._action_set)
    rng = np.random.default_rng(seed)
    h, w = ale.getScreenDims()
    buf = np.empty((h, w, 3), np.uint8)

    def run():
        actions = [action_set[i] for i in rng.integers(0, len(action_set), size=num_frames)]

        def loop():
            for a in actions:
                ale.act(a)
                ale.getScreenRGB(buf)
                if ale.game_over():
                    ale.reset_game()

        return timed(loop)

    run()  # warm-up
    runs = repeat_runs(run, repeats, max_extra)
    e.close()
    return summarize(num_frames, runs)


# --------------------------------------------------------------------------------------------------


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--num-envs", type=int, nargs="+", default=None,
                    help=f"batch sizes N (default: {' '.join(map(str, DEFAULT_NUM_ENVS))})")
    ap.add_argument("--frames", type=int, default=None,
                    help="frames per env per timed call, for every N "
                         "(default: --total-frames / N, at least 4)")
    ap.add_argument("--total-frames", type=int, default=16384,
                    help="frames per timed call summed over the N envs, when --frames is not given "
                         "(default 16384)")
    ap.add_argument("--repeats", type=int, default=7,
                    help="timed calls per N and per ALE loop (default 7; frames/s is the best: "
                         "many short calls make it likely one runs without contention)")
    ap.add_argument("--max-extra-runs", type=int, default=None,
                    help="extra timed calls allowed while the fastest one was contended "
                         f"(other processes >= {CLEAN_OTHER_CORES} cores; default 2 x --repeats)")
    ap.add_argument("--ale-frames", type=int, default=10000,
                    help="frames per timed ALE run (default 10000)")
    ap.add_argument("--no-ale", action="store_true", help="skip the ALE reference")
    ap.add_argument("--no-render", action="store_true",
                    help="game logic only (env.step_state, no frame drawn): shows what rendering "
                         "costs; not comparable with ALE's RGB numbers")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: N = 1, 64, 2048 frames per call, 2 repeats (< 1 minute)")
    args = ap.parse_args(argv)

    if args.quick:
        num_envs = args.num_envs or [1, 64]
        args.total_frames = min(args.total_frames, 2048)
        args.repeats = min(args.repeats, 2)
        args.ale_frames = min(args.ale_frames, 2000)
        args.max_extra_runs = 0 if args.max_extra_runs is None else args.max_extra_runs
    else:
        num_envs = args.num_envs or list(DEFAULT_NUM_ENVS)
    if args.max_extra_runs is None:
        args.max_extra_runs = 2 * args.repeats
    if min(num_envs) < 1 or (args.frames is not None and args.frames < 1) or args.repeats < 1:
        ap.error("--num-envs, --frames and --repeats must be >= 1")

    params = env.default_params()
    dev = jax.devices()[0]
    print(f"jaxpong {git_rev()} | jax {jax.__version__} on {dev.platform} ({dev.device_kind}) | "
          f"nproc {os.cpu_count()} | CPU {cpu_model()}")
    print("frames/s: best of the timed runs (median in brackets). Of the best run: f/CPU-s = "
          "frames per second of this process's CPU time; 'cores' = CPU cores this process used; "
          "'other' = cores other processes kept busy (contention)")

    ale_fps = None
    if not args.no_ale:
        import ale_py

        g = bench_ale_gym(args.ale_frames, args.repeats, args.max_extra_runs)
        r = bench_ale_raw(args.ale_frames, args.repeats, args.max_extra_runs)
        ale_fps = g["fps_best"]
        print()
        print(f"ALE single env (ale-py {ale_py.__version__}), {args.ale_frames} random-action frames "
              f"per timed run, RGB frame every frame:")
        for name, x in (("gymnasium ALE/Pong-v5, frameskip=1, rap=0", g),
                        ("raw ale.act + getScreenRGB loop", r)):
            print(f"  {name:<42} {x['fps_best']:>8.0f} frames/s ({x['fps_median']:.0f})  "
                  f"{x['fps_per_cpu_s']:.0f} frames/CPU-s  cores {x['own_cores']:.2f}  "
                  f"other {x['other_cores']:.2f}  runs {x['runs']}")

    print()
    what = "env.step_state (NO render)" if args.no_render else "env.step (RGB obs every frame)"
    print(f"jaxpong {what}, vmap over N envs inside lax.scan, "
          f"'runs' timed calls per N; x ALE = vs gymnasium ALE single env (best vs best)")
    header = (f"{'N envs':>6} | {'frames/env':>10} | {'frames/s':>9} | {'(median)':>9} | "
              f"{'x ALE':>6} | {'compile s':>9} | {'1st call s':>10} | {'f/CPU-s':>8} | "
              f"{'cores':>5} | {'other':>5} | {'runs':>4} | {'episodes':>8}")
    print(header)
    print("-" * len(header))
    for n in num_envs:
        frames = args.frames or default_frames(n, args.total_frames)
        x = bench_jax(n, frames, args.repeats, args.max_extra_runs, params,
                      render=not args.no_render)
        ratio = f"{x['fps_best'] / ale_fps:6.2f}" if ale_fps else f"{'-':>6}"
        print(f"{n:>6} | {frames:>10} | {x['fps_best']:>9.0f} | {x['fps_median']:>9.0f} | "
              f"{ratio} | {x['compile_s']:>9.2f} | {x['first_s']:>10.2f} | "
              f"{x['fps_per_cpu_s']:>8.0f} | {x['own_cores']:>5.2f} | {x['other_cores']:>5.2f} | "
              f"{x['runs']:>4} | {x['episodes']:>8}",
              flush=True)


if __name__ == "__main__":
    main()
