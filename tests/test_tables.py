"""The shipped data tables equal a fresh measurement from live ALE (see env/tables.py)."""

import numpy as np

from env import tables


def test_pot_thresholds_match_ale():
    diffs = tables.differences("pot_thresholds", np.load(tables.POT_PATH), tables.measure_pot_thresholds())
    assert not diffs, "\n".join(diffs)


def test_glyphs_match_ale():
    diffs = tables.differences("glyphs_5x3", np.load(tables.GLYPH_PATH), tables.measure_glyphs())
    assert not diffs, "\n".join(diffs)


def test_palette_matches_ale():
    diffs = tables.differences("ntsc_palette", np.load(tables.PALETTE_PATH), tables.measure_palette())
    assert not diffs, "\n".join(diffs)
