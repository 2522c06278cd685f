"""What the trainer compiles, and when: XLA compile seconds per phase of a run, with a persistent
compilation cache that starts empty (as ``JAX_COMPILATION_CACHE_DIR`` gives ``train.run``).

1. config A (the defaults): ``init`` and the first chunk, cold;
2. A resumed: A's state copied to the host and put back as ``train.run --resume`` puts a checkpoint
   back (``state_shardings``), the in-memory caches cleared as in a new process, then a chunk: it
   should load the program the fresh state ran from the persistent cache, not compile another;
3. config B: A with another learning rate and starting epsilon (settings no init piece but the
   small assembly reads): its ``init`` should load A's pieces, its chunk compile anew.

Per phase: wall seconds, XLA compile seconds and count (``jax.monitoring``'s backend-compile
events: real compiles, not cache loads), persistent-cache hits, and how many programs the chunk
function holds.

``--cold-inits N`` instead times N cold ``init`` compiles with no persistent cache (in-memory caches
cleared between them), the figure to compare between two checkouts: compile times here vary by
+-20% from one compile to the next.

    PYTHONPATH=. python benchmarks/trainer_compile.py
    PYTHONPATH=. python benchmarks/trainer_compile.py --flags --num-envs 2 --buffer-size 2000   # smaller
    PYTHONPATH=. python benchmarks/trainer_compile.py --cold-inits 3
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cold-inits", type=int, default=0, metavar="N",
                   help="only time N cold init compiles, no persistent cache")
    p.add_argument("--flags", nargs=argparse.REMAINDER, default=[], help="train.run flags of config A (default: none)")
    args = p.parse_args()

    import jax

    cache = None
    if args.cold_inits:
        jax.config.update("jax_enable_compilation_cache", False)
    else:
        cache = tempfile.mkdtemp(prefix="jaxpong-compile-")
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    events = {"compile_s": 0.0, "compiles": 0, "hits": 0}

    def on_duration(event, seconds, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            events["compile_s"] += seconds
            events["compiles"] += 1

    def on_event(event, **_):
        if event == "/jax/compilation_cache/cache_hits":
            events["hits"] += 1

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    jax.monitoring.register_event_listener(on_event)

    import numpy as np

    from train import distributed
    from train.config import from_args
    from train.loop import make_train
    from train.run import parse_args

    rows = []
    if args.cold_inits:
        seconds = []
        for _ in range(args.cold_inits):
            jax.clear_caches()
            before = events["compile_s"]
            jax.block_until_ready(make_train(from_args(parse_args(args.flags))).init(jax.random.PRNGKey(0)))
            seconds.append(events["compile_s"] - before)
        print(f"# {platform.processor() or platform.machine()}, jax {jax.__version__}, "
              f"{' '.join(args.flags) or 'the defaults'}: cold init compile s "
              f"{', '.join(f'{x:.1f}' for x in seconds)} (median {statistics.median(seconds):.1f})")
        return 0

    def phase(name, fn, trainer=None):
        before = dict(events)
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        rows.append((name, time.perf_counter() - t0, events["compile_s"] - before["compile_s"],
                     events["compiles"] - before["compiles"], events["hits"] - before["hits"],
                     trainer.run_chunk._cache_size() if trainer is not None else None))
        return out

    key = jax.random.PRNGKey(0)
    a = make_train(from_args(parse_args(args.flags)))
    state = phase("A: init", lambda: a.init(key))
    state, _ = phase("A: first chunk", lambda: a.run_chunk(state), a)
    state, _ = phase("A: second chunk", lambda: a.run_chunk(state), a)
    host = jax.tree_util.tree_map(np.asarray, state)
    restored = distributed.to_devices(host, a.state_shardings(host))
    jax.clear_caches()  # from here on, as in a new process: only the persistent cache is shared
    phase("A resumed: chunk", lambda: a.run_chunk(restored), a)
    del state, restored, host
    b = make_train(from_args(parse_args([*args.flags, "--learning-rate", "1e-4", "--epsilon-start", "0.5"])))
    state = phase("B (lr 1e-4, epsilon from 0.5): init", lambda: b.init(key))
    phase("B: first chunk", lambda: b.run_chunk(state), b)

    print(f"# {platform.processor() or platform.machine()}, jax {jax.__version__}, config A: "
          f"{' '.join(args.flags) or 'the defaults'}; cache {cache}")
    print("| phase | wall s | XLA compile s | compiles | cache hits | chunk programs |")
    print("|---|---|---|---|---|---|")
    for name, wall, comp, n, hits, programs in rows:
        print(f"| {name} | {wall:.1f} | {comp:.1f} | {n} | {hits} | {'' if programs is None else programs} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
