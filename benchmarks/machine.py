"""Machine facts and CPU load for the benchmark scripts, kept in one place so they all report alike.

On a shared machine it is contention, not the code, that makes two timings differ, so every timing
comes with the cores this process used and the cores other processes took meanwhile.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import time

_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def busy_cpu_s() -> float:
    """CPU-seconds all cores of the machine have been busy (from /proc/stat; 0 where unavailable)."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
    except OSError:
        return 0.0
    return (sum(v) - v[3] - v[4]) / _HZ  # minus idle and iowait


class LoadClock:
    """Started on creation; ``read()`` gives ``(wall_s, own_cores, other_cores)`` since then.

    ``own_cores``: this process's CPU time / wall (threads included); ``other_cores``: the rest of the
    machine's busy CPU time / wall, i.e. how many cores other processes took meanwhile.
    """

    def __init__(self):
        self.t0, self.own0, self.busy0 = time.perf_counter(), sum(os.times()[:2]), busy_cpu_s()

    def read(self) -> tuple[float, float, float]:
        wall = time.perf_counter() - self.t0
        own = sum(os.times()[:2]) - self.own0
        other = max(busy_cpu_s() - self.busy0 - own, 0.0)
        return wall, own / wall, other / wall


def timed(fn):
    """Run ``fn()``; return ``(wall_s, own_cores, other_cores, result)``."""
    clock = LoadClock()
    out = fn()
    return (*clock.read(), out)


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def git_rev(digest_of: tuple[str, ...] = ()) -> str:
    """``git describe`` of the checkout; with ``digest_of`` (paths under the repo root), also a
    sha256 of those files, so that an uncommitted edit of them shows in the report."""
    try:
        out = subprocess.run(["git", "-C", ROOT, "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=10)
        rev = out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        rev = "unknown"
    if not digest_of:
        return rev
    digest = hashlib.sha256()
    for name in digest_of:
        try:
            with open(os.path.join(ROOT, name), "rb") as f:
                digest.update(f.read())
        except OSError:
            pass
    return f"{rev} ({', '.join(os.path.basename(n) for n in digest_of)} sha256 {digest.hexdigest()[:12]})"
