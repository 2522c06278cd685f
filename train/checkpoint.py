"""Checkpoints: a pytree written atomically as one ``.npz`` (leaves keyed by their tree path) with a
JSON ``meta`` entry. A crash mid-write leaves the previous checkpoint intact (temp file + rename);
a truncated, foreign or mismatched file is reported as a ``CheckpointError`` naming it."""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import jax
import numpy as np


class CheckpointError(Exception):
    pass


def _flatten(tree) -> dict[str, np.ndarray]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def atomic_write(path: Path, write) -> None:
    """Call ``write(file)`` on a temp file beside ``path``, fsync it, then rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def save(path: Path, tree, meta: dict) -> None:
    arrays = _flatten(tree)
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    atomic_write(path, lambda f: np.savez(f, **arrays))


def load_meta(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with np.load(path) as data:
            return json.loads(bytes(data["__meta__"]).decode())
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupt or not a jaxpong checkpoint ({type(e).__name__}: {e})") from None


def load(path: Path, template):
    """The tree saved at ``path``, with the structure, shapes and dtypes of ``template``."""
    path = Path(path)
    meta = load_meta(path)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    try:
        with np.load(path) as data:
            for key_path, leaf in leaves:
                key = jax.tree_util.keystr(key_path)
                if key not in data.files:
                    raise CheckpointError(f"checkpoint {path} does not match this run: it lacks {key}")
                value = data[key]
                if value.shape != tuple(leaf.shape) or value.dtype != leaf.dtype:
                    raise CheckpointError(
                        f"checkpoint {path} does not match this run: {key} is {value.dtype}{list(value.shape)}, "
                        f"expected {leaf.dtype}{list(leaf.shape)}"
                    )
                out.append(value)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupt ({type(e).__name__}: {e})") from None
    return jax.tree_util.tree_unflatten(treedef, out), meta
