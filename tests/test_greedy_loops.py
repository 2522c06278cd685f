"""``benchmarks/greedy_loops.py``'s cycle finder on rows whose repetition is known by construction."""

import importlib.util
from pathlib import Path

import numpy as np

_spec = importlib.util.spec_from_file_location(
    "greedy_loops", Path(__file__).resolve().parent.parent / "benchmarks" / "greedy_loops.py")
greedy_loops = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(greedy_loops)


def _rows(positions, scores):
    """Rows of the tracer's layout: six position fields, the two scores, the serve timer."""
    positions = np.asarray(positions)
    return np.concatenate([np.repeat(positions[:, None], 6, axis=1), np.asarray(scores), np.zeros((len(positions), 1))],
                          axis=1).astype(np.int32)


def test_a_cycle_after_a_prefix_is_found_with_its_period_and_start():
    positions = [9, 8, 7] + [1, 2, 3, 4, 5] * 6  # 3 steps in, then a 5-step cycle
    rows = _rows(positions, np.zeros((len(positions), 2)))
    assert greedy_loops.find_cycle(rows) == (5, 3)


def test_a_point_that_repeats_is_one_cycle_though_the_score_grows():
    positions = [1, 2, 3, 4] * 5
    scores = np.stack([np.zeros(20), np.arange(20) // 4], axis=1)  # the opponent scores once a cycle
    assert greedy_loops.find_cycle(_rows(positions, scores)) == (4, 0)


def test_rows_that_do_not_repeat_have_no_cycle():
    positions = list(range(40))
    assert greedy_loops.find_cycle(_rows(positions, np.zeros((40, 2)))) is None
