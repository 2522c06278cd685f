"""Per-HLO-op times of one call of a compiled JAX program, from a ``jax.profiler`` trace: XLA:CPU
emits one event per thunk (a fusion, a copy, a loop's condition), named as in the compiled module,
whose metadata says which line of our code the op came from. What the env and trainer profiles in
``README.md`` are made of."""

from __future__ import annotations

import collections
import glob
import gzip
import json
import os
import shutil
import tempfile
import time

import jax


def hlo_sources(hlo_text: str) -> dict:
    """HLO instruction name -> ``"op (file:line function)"`` from a compiled module's text (its
    op_name metadata and the innermost frame of its stack_frame_id)."""
    import re

    section, files, funcs, locs, frames = None, {}, {}, {}, {}
    for line in hlo_text.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            section = line
            continue
        if section and line and line[0].isdigit():
            key, _, rest = line.partition(" ")
            if section == "FileNames":
                files[key] = os.path.basename(rest.strip('"'))
            elif section == "FunctionNames":
                funcs[key] = rest.strip('"')
            elif section == "FileLocations":
                m = re.search(r"file_name_id=(\d+) function_name_id=(\d+) line=(\d+)", rest)
                if m:
                    locs[key] = f"{files.get(m[1], '?')}:{m[3]} {funcs.get(m[2], '?')}"
            elif section == "StackFrames":
                m = re.search(r"file_location_id=(\d+)", rest)
                if m:
                    frames[key] = locs.get(m[1], "?")
            continue
        section = None if not line or not line[0].isdigit() else section
    out = {}
    for m in re.finditer(r"%?([\w.\-]+) = [^\n]*?metadata=\{op_name=\"([^\"]*)\"(?: stack_frame_id=(\d+))?", hlo_text):
        op = m[2].split("/")[-1]
        out[m[1]] = f"{op} ({frames.get(m[3], '?')})" if m[3] else op
    return out


def op_times(compiled, *args, top: int | None = None):
    """``(wall_s, rows, outputs)`` of one traced call ``compiled(*args)`` (a ``jax.stages.Compiled``,
    called once untraced before; its outputs returned, as it may donate its arguments), rows
    ``(name, calls, total_s, source)``, the most expensive first. Ops
    inside a ``cond`` or ``while`` are rows of their own and also inside their container's time, and
    ops on two threads overlap, so the rows may sum to more than the wall time."""
    sources = hlo_sources(compiled.as_text())
    tmp = tempfile.mkdtemp(prefix="jaxpong_trace_")
    try:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            t0 = time.perf_counter()
            outputs = jax.block_until_ready(compiled(*args))
            wall = time.perf_counter() - t0
        path = glob.glob(os.path.join(tmp, "**", "perfetto_trace.json.gz"), recursive=True)
        if not path:
            return wall, [], outputs
        with gzip.open(path[0]) as f:
            data = json.load(f)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    events = data["traceEvents"] if isinstance(data, dict) else data
    total, calls = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and e.get("name") in sources:
            total[e["name"]] += e["dur"] * 1e-6
            calls[e["name"]] += 1
    return wall, [(name, calls[name], t, sources[name]) for name, t in total.most_common(top)], outputs


def by_category(rows, categories):
    """``{category: seconds}`` over ``rows``; ``categories`` is ``(name, substrings of the op's
    source)`` pairs, the first match wins, the rest is 'other ops'."""
    out = {c: 0.0 for c, _ in categories}
    out["other ops"] = 0.0
    for _, _, secs, src in rows:
        out[next((c for c, keys in categories if any(k in src for k in keys)), "other ops")] += secs
    return out
