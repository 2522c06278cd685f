"""Does a population pay? Total agent steps/s of K agents vmapped in one jitted program
(``make_train(config, agents=K)``, what ``train.run --seeds`` and ``train.sweep --vmap`` run)
against one agent (``make_train(config)``), at the trainer's defaults (``--batch-size`` and
``--train-every`` change them) with the replay buffer warm (``learning_starts=0``, so every step updates).

Each variant is compiled and warmed up first (compile time printed), then ``--rounds`` rounds time
every variant for at least ``--block-s`` seconds of whole chunks, interleaved, so that load from
other processes hits all alike. Per variant: the median total agent steps/s over rounds (all agents
together) and the median of per-round ratios to one agent; from that ratio, the population's wall
clock against its K agents run one after another (``1 / ratio``: below 1 the population pays), and
how much longer each agent takes to a given step than it would alone (``K / ratio``: the factor on a
population member's minutes in eval.csv).

    PYTHONPATH=. python benchmarks/population.py                  # K = 1, 2, 3
    PYTHONPATH=. python benchmarks/population.py --agents 1 4 --chunk-steps 64 --rounds 2
    PYTHONPATH=. python benchmarks/population.py --batch-size 32 --train-every 1   # the 2026-12-17 table
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, nargs="+", default=[1, 2, 3], help="population sizes (1 = one agent, no vmap)")
    p.add_argument("--chunk-steps", type=int, default=128)
    p.add_argument("--batch-size", type=int, default=None, help="default: the trainer's")
    p.add_argument("--train-every", type=int, default=None, help="default: the trainer's")
    p.add_argument("--buffer-size", type=int, default=50_000, help="per agent (smaller than the default's 200k: memory)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--block-s", type=float, default=8.0)
    return p.parse_args()


def main():
    args = parse_args()
    from train.config import Config
    from train.loop import make_train

    config = Config(chunk_steps=args.chunk_steps, buffer_size=args.buffer_size, learning_starts=0, eval_every=0)
    config = dataclasses.replace(config, **{k: v for k, v in (("batch_size", args.batch_size), ("train_every", args.train_every))
                                            if v is not None})
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__} "
          f"({jax.devices()[0].platform}); {config.num_envs} envs, batch {config.batch_size}, "
          f"train_every {config.train_every}, chunk {config.chunk_steps} vector steps")
    variants = {}
    for k in args.agents:
        trainer = make_train(config, agents=0 if k == 1 else k)
        key = jax.random.PRNGKey(0) if k == 1 else jnp.stack([jax.random.PRNGKey(s) for s in range(k)])
        t0 = time.perf_counter()
        state = jax.block_until_ready(trainer.init(key))
        t1 = time.perf_counter()
        state, _ = jax.block_until_ready(trainer.run_chunk(state))
        t2 = time.perf_counter()
        state, _ = jax.block_until_ready(trainer.run_chunk(state))
        t3 = time.perf_counter()
        updates = int(jnp.ravel(state.updates)[0])
        print(f"K={k}: init (compile + run) {t1 - t0:.1f} s, first chunk (compile + run) {t2 - t1:.1f} s, "
              f"second chunk {t3 - t2:.1f} s; updates so far per agent {updates}")
        variants[k] = [trainer, state]

    rates = {k: [] for k in variants}
    for r in range(args.rounds):
        for k, entry in variants.items():
            trainer, state = entry
            steps, t0 = 0, time.perf_counter()
            while True:
                state, out = trainer.run_chunk(state)
                jax.block_until_ready((state, out))
                steps += trainer.agent_steps_per_chunk * k
                if time.perf_counter() - t0 >= args.block_s:
                    break
            entry[1] = state
            rates[k].append(steps / (time.perf_counter() - t0))
        print(f"round {r}: " + "  ".join(f"K={k} {rates[k][-1]:.0f}" for k in variants))

    base = rates[min(variants)]
    print("\n| agents | total agent steps/s (median) | / one agent | wall clock / one after another | "
          "each agent's minutes / alone |")
    print("|---|---|---|---|---|")
    for k in variants:
        ratio = statistics.median(a / b for a, b in zip(rates[k], base))
        print(f"| {k} | {statistics.median(rates[k]):.0f} | {ratio:.2f} | {1 / ratio:.2f} | {k / ratio:.2f} |")


if __name__ == "__main__":
    main()
