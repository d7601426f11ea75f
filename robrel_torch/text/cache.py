"""An on-disk cache of embeddings keyed by a content hash of (featurizer id, text): ``.npy`` shards and a JSON index.

Layout: ``ROOT/<sha256(id)[:16]>/index.json`` (``{"featurizer": id, "shards": [...], "keys": {hash: [shard,
row]}}``) beside the shards ``00000.npy`` ... written once each (``numpy.save``, no pickle: read back with
``allow_pickle=False``).  A put writes a new shard, then the index, both atomically (a temporary file
and ``os.replace``), so a reader never sees a half-written file; two processes writing at once may
lose each other's newest entries, which are then computed again (never served wrong).

The default root is ``$ROBREL_CACHE_DIR``, else ``$XDG_CACHE_HOME/robrel_torch/embeddings``, else
``~/.cache/robrel_torch/embeddings`` (:func:`default_cache_dir`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from ..model.tensor_input import is_integer

__all__ = ["EmbeddingCache", "default_cache_dir", "text_key"]

#: A shard's file name, as :meth:`EmbeddingCache.put` writes it (``00003-4711.npy``; older caches ``00003.npy``).
_SHARD_NAME = re.compile(r"[0-9]+(-[0-9]+)?\.npy")


def default_cache_dir() -> Path:
    """``$ROBREL_CACHE_DIR``, else ``$XDG_CACHE_HOME/robrel_torch/embeddings``, else ``~/.cache/robrel_torch/embeddings``."""
    if os.environ.get("ROBREL_CACHE_DIR"):
        return Path(os.environ["ROBREL_CACHE_DIR"])
    base = Path(os.environ["XDG_CACHE_HOME"]) if os.environ.get("XDG_CACHE_HOME") else Path.home() / ".cache"
    return base / "robrel_torch" / "embeddings"


def text_key(featurizer_id: str, text: str) -> str:
    """The content hash of one entry: ``sha256(id NUL text)``."""
    return hashlib.sha256(featurizer_id.encode() + b"\0" + text.encode()).hexdigest()


def _atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _broken(path: Path, what: str) -> InputDataError:
    """The error of a cache file that cannot be used: ``embedding cache PATH: WHAT; delete the folder to rebuild it``."""
    return InputDataError(f"embedding cache {path}: {what}; delete the folder to rebuild it")


def _index_problem(index: object) -> str | None:
    """What is wrong with a loaded index (``None``: nothing): ``{"featurizer": str, "shards": [names], "keys": {hash:
    [shard, row]}}``, shard names plain ``.npy`` file names (never a path), ``0 <= shard < len(shards)``, ``row >= 0``."""
    if not isinstance(index, dict):
        return f"expected an object, got {type(index).__name__}"
    shards, keys = index.get("shards"), index.get("keys")
    if not isinstance(shards, list) or not all(isinstance(n, str) and _SHARD_NAME.fullmatch(n) for n in shards):
        return "'shards': expected a list of .npy file names"
    if not isinstance(keys, dict):
        return "'keys': expected an object"
    for key, hit in keys.items():
        ok = (isinstance(hit, list) and len(hit) == 2 and all(is_integer(v) for v in hit)
              and 0 <= hit[0] < len(shards) and hit[1] >= 0)
        if not ok:
            return f"'keys': entry {key[:16]}... is {hit!r}, expected [shard, row] with shard in 0..{len(shards) - 1}"
    return None


class EmbeddingCache:
    """Embeddings on disk under ``root`` (created on the first put); :meth:`get` and :meth:`put` by featurizer id."""

    def __init__(self, root: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()
        self._index: dict[str, dict] = {}
        self._shards: dict[tuple[str, str], np.ndarray] = {}

    def _folder(self, featurizer_id: str) -> Path:
        return self.root / hashlib.sha256(featurizer_id.encode()).hexdigest()[:16]

    def _load_index(self, featurizer_id: str) -> dict:
        path = self._folder(featurizer_id) / "index.json"
        if not path.is_file():
            return {"featurizer": featurizer_id, "shards": [], "keys": {}}
        try:
            index = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise _broken(path, f"unreadable index ({exc})") from None
        problem = _index_problem(index)
        if problem:
            raise _broken(path, f"damaged index ({problem})")
        if index.get("featurizer") != featurizer_id:
            raise InputDataError(f"embedding cache {path}: belongs to featurizer {index.get('featurizer')!r}, "
                                 f"expected {featurizer_id!r}")
        return index

    def _shard(self, featurizer_id: str, name: str) -> np.ndarray:
        key = (featurizer_id, name)
        if key not in self._shards:
            path = self._folder(featurizer_id) / name
            try:
                array = np.load(path, allow_pickle=False, mmap_mode="r")
            except (OSError, ValueError) as exc:
                raise _broken(path, f"unreadable shard ({exc})") from None
            if array.ndim != 2 or not np.issubdtype(array.dtype, np.floating):
                raise _broken(path, f"damaged shard (an array {array.dtype} of shape {array.shape}, expected "
                                    "floating vectors (n, k))")
            self._shards[key] = array
        return self._shards[key]

    def get(self, featurizer_id: str, texts: Sequence[str]) -> dict[str, Tensor]:
        """The cached vectors ``(k,)`` of those ``texts`` the cache holds (always read from disk afresh)."""
        index = self._load_index(featurizer_id)
        self._index[featurizer_id] = index
        out: dict[str, Tensor] = {}
        for text in texts:
            hit = index["keys"].get(text_key(featurizer_id, text))
            if hit is not None:
                shard, row = hit
                vectors = self._shard(featurizer_id, index["shards"][shard])
                if row >= vectors.shape[0]:
                    raise _broken(self._folder(featurizer_id) / "index.json", f"damaged index (row {row} of shard "
                                  f"{index['shards'][shard]}, which has {vectors.shape[0]})")
                out[text] = torch.from_numpy(np.array(vectors[row]))
        return out

    def put(self, featurizer_id: str, texts: Sequence[str], vectors: Tensor) -> None:
        """Store ``vectors (n, k)`` of ``texts`` as a new shard (in their dtype) and update the index."""
        if vectors.shape[0] != len(texts):
            raise InputDataError(f"embedding cache: {vectors.shape[0]} vectors for {len(texts)} texts")
        folder = self._folder(featurizer_id)
        folder.mkdir(parents=True, exist_ok=True)
        index = self._load_index(featurizer_id)
        name = f"{len(index['shards']):05d}-{os.getpid()}.npy"
        vectors = vectors.detach().cpu()
        if vectors.dtype == torch.bfloat16:  # NumPy has no bfloat16; float32 holds every bfloat16 exactly
            vectors = vectors.to(torch.float32)
        array = np.ascontiguousarray(vectors.numpy())
        _atomic(folder / name, lambda f: np.save(f, array, allow_pickle=False))
        shard = len(index["shards"])
        index["shards"].append(name)
        for row, text in enumerate(texts):
            index["keys"][text_key(featurizer_id, text)] = [shard, row]
        _atomic(folder / "index.json", lambda f: f.write(json.dumps(index).encode("utf-8")))
        self._index[featurizer_id] = index
