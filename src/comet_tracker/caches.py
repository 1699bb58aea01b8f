"""One in-process cache policy for the package: bounded, least recently used out first, thread-safe.

:class:`BoundedCache` replaces the module-level dictionaries that modules used to trim by hand. It is
meant for values that are costly to build and safe to share (decoded images, rendered backgrounds,
integral images): callers treat what they get as read-only.

* **Size**: at most ``max_size`` entries; ``env`` names an environment variable that overrides it when
  set to an integer (read at every insertion, so a process, or a test, can change it on the fly; values
  under 1 count as 1, an unreadable value falls back to ``max_size``).
* **Eviction**: the least recently used entry goes first; a lookup that hits, an insertion and a
  replacement all count as a use.
* **Locking**: one lock guards the entries, and is never held while a value is being built.
  :meth:`BoundedCache.get_or_create` builds a missing value once per key even when several threads
  ask for it at the same time (the others wait for that one build), while other keys stay usable. A
  build that raises stores nothing; the exception goes to its caller and a waiting thread tries again.

``functools.lru_cache`` stays the tool for small memoised pure functions of their arguments.
"""
from __future__ import annotations

import os
import threading
from collections import OrderedDict
from typing import Callable, Generic, Hashable, Iterator, Optional, TypeVar, Union, overload

__all__ = ["BoundedCache"]

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")
D = TypeVar("D")

_MISSING = object()


class BoundedCache(Generic[K, V]):
    """A mapping of at most :attr:`max_size` entries, least recently used out first (module docstring)."""

    def __init__(self, max_size: int, *, env: Optional[str] = None, name: str = "") -> None:
        if int(max_size) < 1:
            raise ValueError(f"BoundedCache: max_size must be at least 1, got {max_size}")
        self._default_size = int(max_size)
        self.env = env
        self.name = name
        self._data: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[K, tuple[threading.Event, int]] = {}  # key -> (done, id of the building thread)

    def __repr__(self) -> str:
        return f"BoundedCache({self.name or 'unnamed'}: {len(self)}/{self.max_size})"

    @property
    def max_size(self) -> int:
        """The current bound: ``env``'s integer value when it is set and readable, else the constructor's."""
        if self.env:
            text = os.environ.get(self.env, "").strip()
            if text:
                try:
                    return max(1, int(text))
                except ValueError:
                    pass
        return self._default_size

    # ---------------------------------------------------------------------------------------------
    @overload
    def get(self, key: K) -> Optional[V]: ...

    @overload
    def get(self, key: K, default: D) -> Union[V, D]: ...

    def get(self, key, default=None):
        """The value under ``key`` (now the most recently used), or ``default``."""
        with self._lock:
            return self._lookup(key, default)

    def put(self, key: K, value: V) -> None:
        """Store ``value`` under ``key`` as the most recently used, evicting the oldest beyond the bound."""
        with self._lock:
            self._store(key, value)

    def get_or_create(self, key: K, create: Callable[[], V]) -> V:
        """The value under ``key``, built with ``create()`` on a miss, once however many threads ask.

        ``create`` runs without the cache's lock held; it may use this cache for other keys, but asking
        for its own key raises ``RuntimeError`` (it would wait for itself).
        """
        me = threading.get_ident()
        while True:
            with self._lock:
                hit = self._lookup(key, _MISSING)
                if hit is not _MISSING:
                    return hit  # type: ignore[return-value]
                pending = self._building.get(key)
                if pending is None:
                    done = threading.Event()
                    self._building[key] = (done, me)
                    break
            event, owner = pending
            if owner == me:
                raise RuntimeError(f"BoundedCache {self.name or ''}: building {key!r} asked for {key!r} again")
            event.wait()  # then look again: the value is there, or its build failed and this thread tries
        try:
            value = create()
            with self._lock:
                self._store(key, value)
            return value
        finally:
            with self._lock:
                del self._building[key]
            done.set()

    # ---------------------------------------------------------------------------------------------
    def __contains__(self, key: object) -> bool:
        with self._lock:
            return key in self._data

    def __len__(self) -> int:
        with self._lock:
            return len(self._data)

    def keys(self) -> list[K]:
        """The keys, least recently used first (the next to be evicted first)."""
        with self._lock:
            return list(self._data)

    def __iter__(self) -> Iterator[K]:
        return iter(self.keys())

    def pop(self, key: K, default: Optional[V] = None) -> Optional[V]:
        """Remove ``key`` and return its value (or ``default``)."""
        with self._lock:
            return self._data.pop(key, default)

    def clear(self) -> None:
        with self._lock:
            self._data.clear()

    # ---------------------------------------------------------------------------------------------
    def _lookup(self, key, default):
        try:
            value = self._data[key]
        except KeyError:
            return default
        self._data.move_to_end(key)
        return value

    def _store(self, key: K, value: V) -> None:
        self._data[key] = value
        self._data.move_to_end(key)
        bound = self.max_size
        while len(self._data) > bound:
            self._data.popitem(last=False)
