"""Featurizers: one protocol, ``texts -> (n, k)`` tensor, with an ``id`` that names what computes the vectors.

A reward linear in features, ``r(x, y) = <phi(x, y), theta>``, needs ``phi`` of every ``(prompt,
response)`` pair of a preference log and of the policies' samples.  A pair is rendered to one text
(:func:`render_pair`: the prompt, a blank line, the response; TRL's conversational messages through
:func:`render_messages`) and embedded by a :class:`Featurizer`:

- :class:`CallableFeaturizer`: any user callable or ``torch.nn.Module`` taking a list of texts
  (``callable:MODULE:NAME`` on the command line, :func:`load_callable`; importing a module the user
  named is running code on purpose; nothing is ever evaluated from data);
- :class:`~robrel_torch.text.minilm.MiniLMFeaturizer`: all-MiniLM-L6-v2, offline;
- :class:`LookupFeaturizer`: vectors given per pair (``table:FILE``), looked up by exact ``(prompt, response)``.

:func:`embed_texts` runs a featurizer in batches over the distinct texts, through an
:class:`~robrel_torch.text.cache.EmbeddingCache` when one is given, so a second audit of the same log
calls the model zero times.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from ..errors import InputDataError
from .cache import EmbeddingCache

__all__ = ["Featurizer", "CallableFeaturizer", "LookupFeaturizer", "MissingPair", "load_callable", "render_pair",
           "render_messages", "embed_texts", "as_matrix", "DEFAULT_BATCH"]

#: Texts per call of a featurizer in :func:`embed_texts`.
DEFAULT_BATCH = 256


@runtime_checkable
class Featurizer(Protocol):
    """``featurizer(texts) -> (n, k)`` features of ``n`` texts; ``id`` names the model and its version (the cache key)."""

    id: str

    def __call__(self, texts: Sequence[str]) -> Tensor:  # pragma: no cover - protocol
        ...


def render_messages(messages: Sequence[Mapping], where: str) -> str:
    """TRL's conversational form, a list of ``{"role", "content"}`` messages, as text: one ``role: content``
    line per message, joined by newlines (``where`` names the cell in errors)."""
    lines = []
    for i, msg in enumerate(messages):
        if not isinstance(msg, Mapping) or "role" not in msg or "content" not in msg:
            raise InputDataError(f"{where}: message {i + 1} must be an object with 'role' and 'content', got {msg!r:.80}")
        role, content = msg["role"], msg["content"]
        if not isinstance(role, str) or not isinstance(content, str):
            raise InputDataError(f"{where}: message {i + 1}: 'role' and 'content' must be strings")
        lines.append(f"{role}: {content}")
    if not lines:
        raise InputDataError(f"{where}: an empty list of messages, expected at least one")
    return "\n".join(lines)


def render_pair(prompt: str, response: str) -> str:
    """The text of a ``(prompt, response)`` pair that a featurizer embeds: ``prompt + "\\n\\n" + response``."""
    return f"{prompt}\n\n{response}"


def as_matrix(out: object, n: int, who: str) -> Tensor:
    """A featurizer's output (tensor, array or nested lists) as a finite ``(n, k)`` float tensor."""
    if torch.is_tensor(out):
        t = out.detach().cpu()
    else:
        try:
            t = torch.as_tensor(np.asarray(out, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise InputDataError(f"{who}: returned {type(out).__name__}, expected an (n, k) array of numbers "
                                 f"({exc})") from None
    if not t.is_floating_point():
        t = t.to(torch.float64)
    if t.dim() != 2 or t.shape[0] != n or t.shape[1] < 1:
        raise InputDataError(f"{who}: returned shape {tuple(t.shape)} for {n} texts, expected ({n}, k) with k >= 1")
    if not bool(torch.isfinite(t).all()):
        i = int((~torch.isfinite(t)).any(-1).nonzero()[0])
        raise InputDataError(f"{who}: returned a non-finite value for text {i + 1} of a batch")
    return t


@dataclass
class CallableFeaturizer:
    """A user callable or ``torch.nn.Module`` ``fn(texts: list[str]) -> (n, k)`` (tensor, array or lists).

    ``id``: by :func:`load_callable`, ``callable:MODULE:NAME@<hash of the module's source>`` (or the
    object's own ``featurizer_id`` attribute, for weights that change without the source), so the
    cache never serves vectors of an edited function.  ``calls`` counts the calls.
    """

    fn: Callable
    id: str
    calls: int = field(default=0)

    def __call__(self, texts: Sequence[str]) -> Tensor:
        self.calls += 1
        try:
            with torch.no_grad():
                out = self.fn(list(texts))
        except Exception as exc:  # the user's code failed: say whose, not "internal error" (--debug shows the chain)
            raise InputDataError(f"featurizer {self.id}: raised {type(exc).__name__}: {exc}") from exc
        return as_matrix(out, len(texts), f"featurizer {self.id}")


def load_callable(spec: str) -> CallableFeaturizer:
    """``MODULE:NAME`` -> the module attribute as a :class:`CallableFeaturizer` (a class is instantiated with
    no arguments).  Raises :class:`InputDataError` naming what is missing."""
    module_name, sep, name = spec.partition(":")
    if not sep or not module_name or not name:
        raise InputDataError(f"--featurizer callable:{spec}: expected callable:MODULE:NAME")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise InputDataError(f"--featurizer callable:{spec}: cannot import module {module_name!r} ({exc})") from None
    obj = module
    for part in name.split("."):
        if not hasattr(obj, part):
            raise InputDataError(f"--featurizer callable:{spec}: module {module_name!r} has no attribute {name!r}")
        obj = getattr(obj, part)
    if isinstance(obj, type):
        obj = obj()
    if not callable(obj):
        raise InputDataError(f"--featurizer callable:{spec}: {name!r} is not callable")
    tag = getattr(obj, "featurizer_id", None)
    if tag is None:
        try:
            source = inspect.getsource(module)
        except (OSError, TypeError):
            source = ""
        tag = hashlib.sha256(source.encode()).hexdigest()[:16]
    return CallableFeaturizer(obj, f"callable:{module_name}:{name}@{tag}")


class MissingPair(InputDataError):
    """A ``(prompt, response)`` pair a :class:`LookupFeaturizer` has no vector for."""

    def __init__(self, message: str, index: int) -> None:
        super().__init__(message)
        self.index = index


class LookupFeaturizer:
    """Vectors given per ``(prompt, response)`` pair: ``vectors (n, k)`` and ``pairs`` (one per row).

    :meth:`pairs` looks pairs up exactly; ``id`` is a content hash of the table (``source`` names it in
    errors).  It needs no cache.
    """

    def __init__(self, pairs: Sequence[tuple[str, str]], vectors: Tensor, source: str) -> None:
        self.vectors = vectors
        self.source = source
        self.index = {p: i for i, p in enumerate(pairs)}
        digest = hashlib.sha256()
        for p, r in pairs:
            digest.update(p.encode() + b"\0" + r.encode() + b"\0")
        digest.update(np.ascontiguousarray(vectors.numpy()).tobytes())
        self.id = f"table:{digest.hexdigest()[:16]}"

    def __call__(self, texts: Sequence[str]) -> Tensor:
        raise InputDataError(f"{self.source}: a table featurizer looks up (prompt, response) pairs, not texts")

    def pairs(self, prompts: Sequence[str], responses: Sequence[str]) -> Tensor:
        """``(n, k)`` vectors of the pairs; :class:`MissingPair` (with the pair's position) for an unknown one."""
        idx = []
        for i, pair in enumerate(zip(prompts, responses)):
            j = self.index.get(pair)
            if j is None:
                raise MissingPair(f"{self.source}: no embedding for prompt {pair[0]!r:.60}, response {pair[1]!r:.60}", i)
            idx.append(j)
        return self.vectors[torch.as_tensor(idx, dtype=torch.long)]


def _check_texts(distinct: Sequence[object], texts: Sequence[object]) -> None:
    """Every text is a ``str`` that UTF-8 can encode (a lone UTF-16 surrogate cannot be hashed for the cache, nor
    tokenized); the error gives the text's position in ``texts``."""
    for s in distinct:
        if not isinstance(s, str):
            raise InputDataError(f"texts[{list(texts).index(s)}]: expected a string, got {type(s).__name__}")
        try:
            s.encode("utf-8")
        except UnicodeEncodeError as exc:
            raise InputDataError(f"texts[{list(texts).index(s)}]: character {exc.start} is a lone UTF-16 surrogate "
                                 f"\\u{ord(s[exc.start]):04x} (half of a pair); expected Unicode text") from None


def embed_texts(featurizer: Featurizer, texts: Sequence[str], *, cache: EmbeddingCache | None = None,
                batch_size: int = DEFAULT_BATCH, progress: Callable[[int, int], None] | None = None) -> Tensor:
    """``(n, k)`` float64 features of ``texts``: each distinct text embedded once, in batches of ``batch_size``;
    with a ``cache``, only the texts it does not hold yet (and those are stored).  ``progress(done, total)``
    after each batch, counting distinct texts."""
    distinct = list(dict.fromkeys(texts))
    _check_texts(distinct, texts)
    found = cache.get(featurizer.id, distinct) if cache is not None else {}
    todo = [s for s in distinct if s not in found]
    total, done = len(distinct), len(distinct) - len(todo)
    if progress is not None:
        progress(done, total)
    for a in range(0, len(todo), batch_size):
        batch = todo[a:a + batch_size]
        vec = as_matrix(featurizer(batch), len(batch), f"featurizer {featurizer.id}")
        if cache is not None:
            cache.put(featurizer.id, batch, vec)
        found.update(zip(batch, vec.to(torch.float64)))
        done += len(batch)
        if progress is not None:
            progress(done, total)
    if not texts:
        return torch.zeros(0, 0, dtype=torch.float64)
    dims = {int(v.shape[-1]) for v in found.values()}
    if len(dims) != 1:
        raise InputDataError(f"featurizer {featurizer.id}: vectors of different lengths {sorted(dims)}")
    rows = {s: i for i, s in enumerate(distinct)}
    table = torch.stack([found[s].to(torch.float64) for s in distinct])
    if cache is not None and done > len(todo):  # cached vectors are checked as fresh ones are (a cache file is data)
        table = as_matrix(table, len(distinct), f"embedding cache {cache.root} of featurizer {featurizer.id}")
    return table[torch.as_tensor([rows[s] for s in texts], dtype=torch.long)]
