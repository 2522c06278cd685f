"""The timing every benchmark here shares: warm-up, interleaved rounds, the load clock, best and
median, per-round ratios, and the consumer that makes a jitted rollout read its whole output.

These machines are shared and noisy, so a comparison is only made between systems timed side by
side: every system runs once per round, round after round, so contention hits all of them alike, and
a ratio is taken per round (against the reference timed in the same round) before its median.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from machine import LoadClock


@dataclass(frozen=True)
class Sample:
    """One timed run: wall seconds, units of work done (steps, frames, updates), and the cores this
    process and the rest of the machine used meanwhile."""

    wall: float
    units: float
    cores: float
    other: float

    @property
    def rate(self) -> float:
        return self.units / self.wall


def time_call(fn) -> Sample:
    """Run ``fn()`` once; it returns the units of work it did."""
    clock = LoadClock()
    units = fn()
    wall, cores, other = clock.read()
    return Sample(wall, float(units), cores, other)


def time_block(fn, block_s: float) -> Sample:
    """Call ``fn()`` (returning units done) until ``block_s`` seconds have passed, at least once."""
    clock, units = LoadClock(), 0.0
    while True:
        units += fn()
        if time.perf_counter() - clock.t0 >= block_s:
            break
    wall, cores, other = clock.read()
    return Sample(wall, units, cores, other)


def interleave(systems: dict, rounds: int, block_s: float | None = None, warm_up: bool = True,
               report=print, unit_format="{:.0f}") -> dict:
    """``{name: [Sample per round]}``: each system (a callable returning units done) warmed up once,
    then timed once per round, round after round, in order. ``block_s``: repeat calls for that long."""
    if warm_up:
        for fn in systems.values():
            fn()
    results = {name: [] for name in systems}
    for r in range(rounds):
        for name, fn in systems.items():
            results[name].append(time_block(fn, block_s) if block_s else time_call(fn))
        if report:
            line = "  ".join(f"{n} {unit_format.format(s[-1].rate)}" for n, s in results.items())
            report(f"  round {r + 1}/{rounds}: {line}", flush=True)
    return results


def best(samples) -> Sample:
    return max(samples, key=lambda s: s.rate)


def summary(samples) -> dict:
    """Best and median rate; the load of the best run."""
    top = best(samples)
    return {"best": top.rate, "median": statistics.median(s.rate for s in samples), "cores": top.cores,
            "other": top.other, "runs": len(samples)}


def round_ratio(samples, reference_rounds) -> float:
    """Median over rounds of ``rate / reference rate`` of the same round (``reference_rounds``: one
    rate per round, e.g. the faster of several reference settings)."""
    return statistics.median(s.rate / ref for s, ref in zip(samples, reference_rounds))


def fastest_per_round(results: dict, names) -> list[float]:
    """Per round, the highest rate among ``names`` (the reference when it has several settings)."""
    rounds = len(next(iter(results.values())))
    return [max(results[n][r].rate for n in names) for r in range(rounds)]


def compile_seconds(jitted, *args):
    """``(compiled, seconds)`` of ``jitted.lower(*args).compile()``: compile time, reported on its own."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def consume(x):
    """A uint32 that depends on reading every element of ``x``: for uint8 frames the max over every
    byte. XLA:CPU vectorises a uint8 max reduction (~35 GB/s measured here) but not an integer sum
    (~1 GB/s), which would time the consumer instead of the env. Pass it arrays that are already in
    memory (read from a loop's carry), or XLA fuses the producer into the reduction and recomputes
    it per element."""
    if x.dtype == jnp.uint8:
        return jnp.max(x).astype(jnp.uint32)
    return jnp.sum(x).astype(jnp.uint32)
