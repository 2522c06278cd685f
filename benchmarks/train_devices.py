"""Training throughput (agent steps/s) of ``train.loop.make_train`` on 1 and on 2 devices, side by
side in one process, and on a GPU when there is one.

The trainer's data-parallel path (``shard_map`` over a ``"data"`` mesh) is timed against the same
config on one device. On a CPU-only machine the two devices are forced with
``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (set here before JAX starts unless
``--no-force``): both "devices" share the same cores, so the ratio shows the cost of the sharded
program (collectives, the combined batch) rather than a speed-up; on a real multi-device machine
it is the scaling. Default config: the project's (8 envs, batch 32, one update per vector step)
with a 20k-transition buffer, learning from the first step.

Each variant: ``init`` and two warm-up chunks (the first compiles; both times printed), then
``--rounds`` interleaved rounds timing one chunk each with ``jax.block_until_ready``; steps/s is the
median over rounds and the ratio the median of per-round ratios (robust to a noisy machine).

    PYTHONPATH=. python benchmarks/train_devices.py
    PYTHONPATH=. python benchmarks/train_devices.py --quick
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--chunk-steps", type=int, default=128)
    p.add_argument("--buffer-size", type=int, default=20_000)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2])
    p.add_argument("--no-force", action="store_true", help="do not force 2 host devices (use the real ones)")
    p.add_argument("--quick", action="store_true", help="smoke run: short chunks, 2 rounds")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.quick:
        args.chunk_steps, args.rounds = 16, 2
    if not args.no_force:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={max(args.devices)}").strip()
    import dataclasses

    import jax

    from train.config import Config
    from train.loop import make_train

    print(f"jax {jax.__version__}, devices: {jax.devices()}, cores: {os.cpu_count()}")
    base = Config(num_envs=args.num_envs, chunk_steps=args.chunk_steps, buffer_size=args.buffer_size, learning_starts=0,
                  eval_every=0, gif_frames=0)
    variants = {}
    for d in args.devices:
        if d > jax.device_count():
            print(f"devices={d}: skipped, only {jax.device_count()} devices")
            continue
        trainer = make_train(dataclasses.replace(base, devices=d))
        t0 = time.perf_counter()
        state = jax.block_until_ready(trainer.init(jax.random.PRNGKey(0)))
        t_init = time.perf_counter() - t0
        warm = []
        for _ in range(2):
            t0 = time.perf_counter()
            state, out = jax.block_until_ready(trainer.run_chunk(state))
            warm.append(time.perf_counter() - t0)
        print(f"devices={d}: init {t_init:.1f} s, first chunk (compile + run) {warm[0]:.1f} s, second {warm[1]:.2f} s")
        variants[d] = [trainer, state]
    rates = {d: [] for d in variants}
    for _ in range(args.rounds):
        for d, (trainer, state) in variants.items():
            t0 = time.perf_counter()
            state, out = jax.block_until_ready(trainer.run_chunk(state))
            rates[d].append(trainer.agent_steps_per_chunk / (time.perf_counter() - t0))
            variants[d][1] = state
    ref = min(variants)
    for d in variants:
        ratio = statistics.median(a / b for a, b in zip(rates[d], rates[ref]))
        print(f"devices={d}: {statistics.median(rates[d]):8.1f} agent steps/s (median of {args.rounds}), "
              f"ratio to devices={ref}: {ratio:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
