"""Regenerate jaxpong's three data tables from live ALE, the oracle the game must match.

The JAX game ships three tables it cannot derive from first principles:

* ``jaxpong/data/pot_thresholds.npy`` -- int64 (83, 3), rows ``(R, reading below R, reading from R on)``: where the
  player's potentiometer reading RAM[4] steps up as ALE's paddle resistance R grows.
* ``jaxpong/data/glyphs_5x3.npy`` -- uint8 (10, 5, 3), 1 = lit 4x4-pixel cell: the score digit bitmaps.
* ``jaxpong/data/ntsc_palette.npy`` -- uint8 (128, 4), row k = ALE's NTSC colour for palette index 2k as
  ``(R, G, B, grayscale)``, exactly as ``getScreenRGB`` / ``getScreenGrayscale`` report it (the TIA ignores bit 0).

The project owns these tables: instead of numbers copied from elsewhere, they are measured here from ALE Pong, so
anyone can regenerate them or check that the shipped files still equal what ALE does::

    python -m env.tables           # measure, write all three files atomically into jaxpong/data/
    python -m env.tables --check   # measure, compare with the shipped files, exit 1 on any mismatch

How the resistance R moves (ale-py 0.12.1, ``ALEState::applyActionPaddles``, confirmed by measurement): it starts at
``(27450 + 790196) // 2 = 408823`` after every reset; each frame, ``ale.act(action, s)`` adds
``delta = trunc(23000 * double(float32(s)))`` for ``Action.LEFT``/``LEFTFIRE`` (gym actions 3/5) and subtracts it for
``Action.RIGHT``/``RIGHTFIRE`` (gym actions 2/4), then clamps R to [27450, 790196]. The strength reaches ALE as a
float32 and the product is taken in double precision, so ``s = d / 23000`` can give ``d - 1`` (d = 4200 gives 4199);
``_strength`` picks an ``s`` that gives ``d`` exactly, in float32 or double. ``cloneState``/``restoreState`` save and
restore R, so every measurement starts from one state cloned after reset.

How the palette is shown (Pong ROM): the colours of frame t+1 are ``(base + nibble_swap(RAM[10])) & 0xFF``, computed
in frame t's overscan, with base 0x22 for the background. During play RAM[10] is cleared every frame; in attract mode
(reached by setting the game timer RAM[9] to 0, after which RAM[16] = 0) it is left alone, only incrementing when the
frame counter RAM[8] wraps 255 -> 0. So in attract mode, RAM[10] = v for v in 0..255 paints the background with each
of the 128 even palette indices in turn.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from pathlib import Path

import ale_py
import gymnasium as gym
import numpy as np

gym.register_envs(ale_py)

DATA_DIR = Path(__file__).resolve().parents[1] / "jaxpong" / "data"
POT_PATH = DATA_DIR / "pot_thresholds.npy"
GLYPH_PATH = DATA_DIR / "glyphs_5x3.npy"
PALETTE_PATH = DATA_DIR / "ntsc_palette.npy"

from jaxpong.state import PADDLE_DEFAULT as PADDLE_START  # noqa: E402  (408823)
from jaxpong.state import PADDLE_DELTA, PADDLE_MAX, PADDLE_MIN  # noqa: E402
POT_FRAMES = 17  # frames 0..16: enough to reach any R from PADDLE_START; frame 16 is a player frame
BACKGROUND = 34  # palette index of the background
ENEMY_SCORE = 13  # RAM index
ONES_ROWS, ONES_COLS = slice(1, 21), slice(36, 48)  # enemy ones digit: 5 x 3 cells of 4 x 4 px
GAME_TIMER, COLOUR_SHIFT, GAME_ACTIVE = 9, 10, 16  # RAM indices: timer (0 ends the game), colour shift, 0 = attract
BACKGROUND_PIXEL, WALL_PIXEL = (22, 0), (30, 0)  # (row, col) of a background pixel and of a white wall pixel
WALL = 0x0F  # base of the walls' colour: index (0x0F + nibble_swap(RAM[10])) & 0xFE, measured for every byte
KNOWN_COLOURS = {  # palette index -> (R, G, B, grayscale), as ALE 0.12.1 reports them
    0x22: (144, 72, 17, 87),  # background
    0x0E: (236, 236, 236, 236),  # walls and ball
    0x38: (213, 130, 74, 148),  # enemy paddle and score
    0xC8: (92, 186, 92, 147),  # player paddle and score
    0xE4: (109, 118, 43, 107),
}


def make_ale() -> ale_py.ALEInterface:
    """ALE Pong as the project measures it, just after reset."""
    env = gym.make("ALE/Pong-v5", frameskip=1, repeat_action_probability=0.0)
    env.reset(seed=0)
    return env.unwrapped.ale


def _strength(delta: int) -> float:
    """A paddle strength for which ALE moves R by exactly ``delta`` (0 < delta <= 23000)."""
    s = float(np.float32((delta + 0.5) / PADDLE_DELTA))
    assert int(PADDLE_DELTA * s) == delta, (delta, s)
    return s


def pot_reading(ale: ale_py.ALEInterface, start: ale_py.ALEState, resistance: int) -> int:
    """RAM[4] on a player frame with the paddle resistance at ``resistance``, starting from reset state ``start``.

    Always runs the same POT_FRAMES frames after reset (moving R greedily, then NOOP), so every reading is taken at the
    same point of the same trajectory and differs only in R.
    """
    assert PADDLE_MIN <= resistance <= PADDLE_MAX, resistance
    ale.restoreState(start)
    r = PADDLE_START
    for _ in range(POT_FRAMES):
        delta = max(-PADDLE_DELTA, min(PADDLE_DELTA, resistance - r))
        if delta > 0:
            ale.act(ale_py.Action.LEFT, _strength(delta))
        elif delta < 0:
            ale.act(ale_py.Action.RIGHT, _strength(-delta))
        else:
            ale.act(ale_py.Action.NOOP)
        r += delta
    assert r == resistance, (r, resistance)
    ram = ale.getRAM()
    assert ram[8] % 2 == 0, "not a player frame: RAM[4] would be the other paddle's pot"
    return int(ram[4])


def measure_pot_thresholds() -> np.ndarray:
    """Every R where the reading changes, found exactly by bisection over integer R.

    Assumes the reading is a non-decreasing step function of R (an interval whose ends read the same holds no step).
    Returns int64 rows ``(R, reading at R - 1, reading at R)`` in increasing R.
    """
    ale = make_ale()
    start = ale.cloneState()
    read = functools.partial(pot_reading, ale, start)
    rows = []
    stack = [(PADDLE_MIN, read(PADDLE_MIN), PADDLE_MAX, read(PADDLE_MAX))]
    while stack:
        lo, r_lo, hi, r_hi = stack.pop()
        if r_lo == r_hi:
            continue
        if hi == lo + 1:
            rows.append((hi, r_lo, r_hi))
            continue
        mid = (lo + hi) // 2
        r_mid = read(mid)
        stack += [(lo, r_lo, mid, r_mid), (mid, r_mid, hi, r_hi)]
    return np.array(sorted(rows), dtype=np.int64)


def measure_glyphs() -> np.ndarray:
    """The 10 score digit bitmaps, read off the enemy's ones digit with RAM[13] set to each digit."""
    ale = make_ale()
    ale.act(ale_py.Action.NOOP)  # step 0 still renders the attract colours; normal colours from step 1
    start = ale.cloneState()
    glyphs = np.zeros((10, 5, 3), dtype=np.uint8)
    for digit in range(10):
        ale.restoreState(start)
        ale.setRAM(ENEMY_SCORE, digit)
        ale.act(ale_py.Action.NOOP)  # overscan computes the digit pointers from the score ...
        ale.act(ale_py.Action.NOOP)  # ... and the next frame draws them
        cells = (ale.getScreen()[ONES_ROWS, ONES_COLS] != BACKGROUND).reshape(5, 4, 3, 4)
        lit = cells.any(axis=(1, 3))
        assert (lit == cells.all(axis=(1, 3))).all(), f"digit {digit}: a 4x4 cell is not uniform"
        glyphs[digit] = lit
    return glyphs


def _nibble_swap(v: int) -> int:
    return ((v << 4) | (v >> 4)) & 0xFF


def measure_palette() -> np.ndarray:
    """ALE's NTSC palette, read off the background with the attract-mode colour shift RAM[10] set to each byte.

    Returns uint8 rows ``(R, G, B, grayscale)``; row k is palette index 2k.
    """
    ale = make_ale()
    ale.setRAM(GAME_TIMER, 0)
    ale.act(ale_py.Action.NOOP)  # the game times out: attract mode from here on
    assert ale.getRAM()[GAME_ACTIVE] == 0, "not in attract mode"
    start = ale.cloneState()
    palette = np.zeros((128, 4), dtype=np.uint8)
    filled = np.zeros(128, dtype=bool)
    frames = []
    for v in range(256):
        ale.restoreState(start)
        ale.setRAM(COLOUR_SHIFT, v)
        ale.act(ale_py.Action.NOOP)  # overscan computes the colours from RAM[10] ...
        ale.act(ale_py.Action.NOOP)  # ... and the next frame draws with them
        ram = ale.getRAM()
        assert ram[GAME_ACTIVE] == 0 and ram[COLOUR_SHIFT] == v, f"v={v}: left attract mode or RAM[10] moved"
        screen, rgb, gray = ale.getScreen(), ale.getScreenRGB(), ale.getScreenGrayscale()
        index = int(screen[BACKGROUND_PIXEL])
        assert index == (BACKGROUND + _nibble_swap(v)) & 0xFE, f"v={v}: background has palette index {index}"
        wall = int(screen[WALL_PIXEL])
        assert wall == (WALL + _nibble_swap(v)) & 0xFE, f"v={v}: wall has palette index {wall}"
        entry = (*rgb[BACKGROUND_PIXEL], gray[BACKGROUND_PIXEL])
        if filled[index // 2]:
            assert tuple(palette[index // 2]) == entry, f"index {index}: two different colours"
        palette[index // 2], filled[index // 2] = entry, True
        frames.append((screen, rgb, gray))
    assert filled.all(), f"palette indices never shown: {(2 * np.flatnonzero(~filled)).tolist()}"
    for screen, rgb, gray in frames:  # every pixel of every frame (walls, scores, paddles too) agrees with the table
        assert (palette[screen // 2, :3] == rgb).all() and (palette[screen // 2, 3] == gray).all()
    for index, colour in KNOWN_COLOURS.items():
        assert tuple(palette[index // 2].tolist()) == colour, f"index {index:#04x}: {palette[index // 2].tolist()}"
    return palette


def differences(name: str, shipped: np.ndarray, measured: np.ndarray) -> list[str]:
    """Human-readable differences between a shipped table and its ALE measurement (empty if bit for bit equal)."""
    if shipped.dtype != measured.dtype or shipped.shape != measured.shape:
        return [f"{name}: shipped {shipped.dtype}{shipped.shape}, ALE gives {measured.dtype}{measured.shape}"]
    rows = np.flatnonzero((shipped != measured).reshape(len(shipped), -1).any(axis=1))
    return [f"{name}[{i}]: shipped {shipped[i].tolist()}, ALE gives {measured[i].tolist()}" for i in rows]


def _save_atomic(path: Path, array: np.ndarray) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.save(f, array)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m env.tables", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare the shipped tables with ALE")
    args = parser.parse_args(argv)
    tables = {POT_PATH: measure_pot_thresholds(), GLYPH_PATH: measure_glyphs(), PALETTE_PATH: measure_palette()}
    if args.check:
        problems = []
        for path, measured in tables.items():
            if not path.exists():
                problems.append(f"{path}: missing")
                continue
            problems += differences(path.name, np.load(path), measured)
        for line in problems:
            print(line, file=sys.stderr)
        if problems:
            print("shipped tables differ from ALE; regenerate with: python -m env.tables", file=sys.stderr)
            return 1
        print("shipped tables equal ALE: " + ", ".join(path.name for path in tables))
        return 0
    for path, table in tables.items():
        _save_atomic(path, table)
        print(f"wrote {path} {table.dtype}{table.shape}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
