"""Parity report: jaxpong against live ALE, frame by frame, per policy.

    python -m env.parity                      # every policy, one whole episode each
    python -m env.parity --frames 200000 --policies tracking --seed 3

For each policy it prints the frames compared, the share identical (frame pixels, reward, terminal
and every mirrored RAM byte), the first divergence and the classes of mismatch. The exit status is
1 if any frame differed, so the report doubles as a check.
"""

from __future__ import annotations

import argparse
import sys
import time

from env.ale import POLICIES, run_side_by_side


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m env.parity", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--policies",
        nargs="+",
        default=list(POLICIES),
        choices=list(POLICIES),
        help="policies to play (default: all)",
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=1,
        help="frames per policy; the last episode is always played to its end (default: 1 = one episode)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the policies' random numbers")
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error(f"--frames must be >= 1, got {args.frames}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0 (numpy's seeds are non-negative), got {args.seed}")

    print(f"{'policy':<10} {'episodes':>8} {'frames':>9} {'identical':>10} {'first divergence':>17}  seconds")
    all_identical = True
    for name in args.policies:
        start = time.perf_counter()
        r = run_side_by_side(name, args.frames, seed=args.seed)
        first = "none" if r.first_divergence is None else str(r.first_divergence)
        print(
            f"{name:<10} {r.episodes:>8} {r.frames:>9} {r.percent:>9.4f}% {first:>17}"
            f"  {time.perf_counter() - start:7.1f}"
        )
        print(f"{'':<10} final scores (player, enemy): {r.scores}")
        if r.first_divergence is not None:
            all_identical = False
            print(f"{'':<10} first: {r.divergence}")
            for cls, n in sorted(r.mismatch_classes.items(), key=lambda kv: -kv[1]):
                print(f"{'':<10} {cls}: {n} frames")
    return 0 if all_identical else 1


if __name__ == "__main__":
    sys.exit(main())
