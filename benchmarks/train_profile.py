"""Where a training chunk's time goes: per-op times of one ``run_chunk`` call of ``train.run``'s
trainer (its default network, batch and replay ratio; learning from the first step, so every call
makes its updates), from a ``jax.profiler`` trace, summed by what each op computes.

The trainer is update-bound; this says which part of the update, and that the env and the replay
buffer are not what to speed up.

    PYTHONPATH=. python benchmarks/train_profile.py                 # the defaults, 64 vector steps
    PYTHONPATH=. python benchmarks/train_profile.py --top 30        # and the 30 slowest ops
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import op_trace  # noqa: E402
from machine import cpu_model, git_rev  # noqa: E402

from train.config import Config  # noqa: E402
from train.loop import make_train  # noqa: E402

CATEGORIES = (  # (what, substrings of "op (file:line function)"); the first match wins
    ("containers: cond / while (their ops are counted in the rows below too)", ("cond (", "while (")),
    ("convolution products (ShiftConv, FrameConv and their VJP)", ("dot_general (network.py",)),
    ("dense-layer products (flax Dense)", ("dot_general (linear.py",)),
    ("space-to-depth and frame-folding copies", ("space_to_depth", "frames_to_depth")),
    ("ReLU, tap sums, pads, concatenations (network.py)", ("network.py",)),
    ("optimizer: Adam, gradient clipping, apply", ("update.py:4", "_tree_math", "_clipping", "_adam", "transform.py",
                                                   "alias.py")),
    ("loss and targets (update.py)", ("update.py",)),
    ("env (jaxpong/)", ("game.py", "env.py", "pooled.py", "resize.py", "render.py", "vector.py", "core.py",
                        "wrappers.py", "shaping.py", "tree.py")),
    ("replay buffer (buffer.py)", ("buffer.py",)),
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chunk-steps", type=int, default=64, help="vector steps in the traced call")
    ap.add_argument("--buffer-size", type=int, default=20_000)
    ap.add_argument("--top", type=int, default=0, help="also list the N slowest ops")
    args = ap.parse_args(argv)

    config = Config(num_envs=8, chunk_steps=args.chunk_steps, buffer_size=args.buffer_size, learning_starts=0,
                    gif_frames=0)
    trainer = make_train(config)
    state = jax.block_until_ready(trainer.init(jax.random.PRNGKey(0)))
    t0 = time.perf_counter()
    compiled = trainer.run_chunk.lower(state).compile()
    compile_s = time.perf_counter() - t0
    state, _ = jax.block_until_ready(compiled(state))
    before = int(state.updates)
    wall, rows, (state, _) = op_trace.op_times(compiled, state)
    updates = int(state.updates) - before
    steps = config.chunk_steps
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores; jaxpong {git_rev()}; jax {jax.__version__}")
    print(f"trainer: batch {config.batch_size}, an update every {config.train_every} vector steps of "
          f"{config.num_envs} envs, dueling {config.dueling}; compile {compile_s:.1f} s")
    print(f"one traced call: {steps} vector steps, {updates} updates, {wall:.3f} s wall = {wall / steps * 1e3:.1f} ms per "
          f"vector step ({steps * config.num_envs / wall:.0f} agent steps/s)")
    cats = op_trace.by_category(rows, CATEGORIES)
    container = CATEGORIES[0][0]
    busy = sum(s for c, s in cats.items() if c != container)
    print(f"\n{'what':<72} | {'ms/vector step':>14} | {'% of op time':>12}")
    print("-" * 106)
    for cat, secs in sorted(cats.items(), key=lambda kv: -kv[1]):
        share = "" if cat == container else f"{100 * secs / busy:11.1f}%"
        print(f"{cat:<72} | {secs / steps * 1e3:14.2f} | {share:>12}")
    print(f"(op time outside containers: {busy:.3f} s; ops on two threads overlap, so it may exceed the wall time)")
    if args.top:
        print(f"\n{'op':<28} | {'calls':>5} | {'ms':>8} | source")
        for name, calls, secs, src in rows[: args.top]:
            print(f"{name:<28} | {calls:>5} | {secs * 1e3:8.1f} | {src}")


if __name__ == "__main__":
    main()
