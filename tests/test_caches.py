"""BoundedCache: least-recently-used eviction, the size bound and its environment override, and
get-or-create that builds once per key under concurrent callers."""
from __future__ import annotations

import threading
import time

import pytest

from comet_tracker.caches import BoundedCache


def test_evicts_the_least_recently_used_first():
    c = BoundedCache(3)
    for k in "abc":
        c.put(k, k.upper())
    assert c.keys() == ["a", "b", "c"]
    assert c.get("a") == "A"  # a hit makes "a" the most recently used
    c.put("d", "D")
    assert c.keys() == ["c", "a", "d"]
    assert "b" not in c and len(c) == 3
    c.put("c", "C2")  # a replacement is a use too
    c.put("e", "E")
    assert c.keys() == ["d", "c", "e"]
    assert c.get("c") == "C2"
    assert c.get("a") is None and c.get("a", 0) == 0  # a miss does not insert
    assert "a" not in c


def test_get_or_create_builds_a_miss_once_and_counts_as_a_use():
    c = BoundedCache(2)
    calls = []

    def build(k):
        calls.append(k)
        return k * 2

    assert c.get_or_create("x", lambda: build("x")) == "xx"
    assert c.get_or_create("x", lambda: build("x")) == "xx"
    assert calls == ["x"]
    c.get_or_create("y", lambda: build("y"))
    c.get_or_create("x", lambda: build("x"))  # hit: x is now newer than y
    c.get_or_create("z", lambda: build("z"))
    assert c.keys() == ["x", "z"] and calls == ["x", "y", "z"]


def test_size_bound_and_its_environment_override(monkeypatch):
    with pytest.raises(ValueError, match="at least 1"):
        BoundedCache(0)
    monkeypatch.delenv("COMET_TEST_CACHE", raising=False)
    c = BoundedCache(4, env="COMET_TEST_CACHE")
    assert c.max_size == 4
    for i in range(6):
        c.put(i, i)
    assert c.keys() == [2, 3, 4, 5]
    monkeypatch.setenv("COMET_TEST_CACHE", "2")  # read at every insertion
    assert c.max_size == 2
    c.put(6, 6)
    assert c.keys() == [5, 6]
    monkeypatch.setenv("COMET_TEST_CACHE", "0")
    assert c.max_size == 1
    monkeypatch.setenv("COMET_TEST_CACHE", "lots")
    assert c.max_size == 4
    monkeypatch.setenv("COMET_TEST_CACHE", " ")
    assert c.max_size == 4


def test_a_failed_build_stores_nothing_and_the_next_caller_retries():
    c = BoundedCache(2)

    def boom():
        raise OSError("disk gone")

    with pytest.raises(OSError, match="disk gone"):
        c.get_or_create("k", boom)
    assert "k" not in c
    assert c.get_or_create("k", lambda: 5) == 5


def test_a_build_asking_for_its_own_key_raises_instead_of_hanging():
    c = BoundedCache(2)
    with pytest.raises(RuntimeError, match="again"):
        c.get_or_create("k", lambda: c.get_or_create("k", lambda: 1))
    assert "k" not in c
    # other keys may be used from inside a build
    assert c.get_or_create("outer", lambda: c.get_or_create("inner", lambda: 1) + 1) == 2
    assert c.keys() == ["inner", "outer"]


def test_concurrent_get_or_create_builds_each_key_once():
    c = BoundedCache(8)
    calls: dict[str, int] = {}
    lock = threading.Lock()
    start = threading.Barrier(12)

    def build(key):
        with lock:
            calls[key] = calls.get(key, 0) + 1
        time.sleep(0.05)  # long enough that every thread arrives while the first build runs
        return object()

    results: dict[int, object] = {}

    def worker(i):
        key = "ab"[i % 2]
        start.wait()
        results[i] = c.get_or_create(key, lambda: build(key))

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert calls == {"a": 1, "b": 1}
    assert len({id(results[i]) for i in range(0, 12, 2)}) == 1  # every caller of "a" got the same object
    assert len({id(results[i]) for i in range(1, 12, 2)}) == 1
    assert results[0] is not results[1]


def test_a_slow_build_does_not_block_other_keys():
    c = BoundedCache(4)
    started, release = threading.Event(), threading.Event()

    def slow():
        started.set()
        release.wait(10)
        return "slow"

    t = threading.Thread(target=lambda: c.get_or_create("slow", slow))
    t.start()
    assert started.wait(10)
    t0 = time.perf_counter()
    assert c.get_or_create("fast", lambda: "fast") == "fast"  # not stuck behind the other build
    c.put("p", 1)
    assert c.get("p") == 1
    assert time.perf_counter() - t0 < 1.0
    release.set()
    t.join(10)
    assert c.get("slow") == "slow"


def test_waiters_retry_after_a_failed_concurrent_build():
    c = BoundedCache(2)
    started, release = threading.Event(), threading.Event()
    got = []

    def failing():
        started.set()
        release.wait(10)
        raise ValueError("first build fails")

    def first():
        with pytest.raises(ValueError):
            c.get_or_create("k", failing)

    t1 = threading.Thread(target=first)
    t1.start()
    assert started.wait(10)
    t2 = threading.Thread(target=lambda: got.append(c.get_or_create("k", lambda: "second")))
    t2.start()
    time.sleep(0.05)
    release.set()
    t1.join(10)
    t2.join(10)
    assert got == ["second"] and c.get("k") == "second"


def test_pop_clear_and_repr():
    c = BoundedCache(3, name="demo")
    c.put(1, "one")
    c.put(2, "two")
    assert c.pop(1) == "one" and c.pop(1) is None
    assert list(c) == [2]
    assert "demo" in repr(c) and "1/3" in repr(c)
    c.clear()
    assert len(c) == 0


# --------------------------------------------------------------------------------------------------
# the data package's caches
# --------------------------------------------------------------------------------------------------
def test_generator_backgrounds_are_bounded_by_COMET_SYNTH_CACHE(monkeypatch):
    from comet_tracker.data import synth_background
    from comet_tracker.data.synthetic import SynthConfig, make_sequence

    cfg = SynthConfig.clean(width=96, height=64, frames=2, scene_weights={"flat": 1.0}, class_weights={"car": 1.0})
    monkeypatch.setenv("COMET_SYNTH_CACHE", "1")
    cache = synth_background._cache
    assert cache.max_size == 1
    a, b = make_sequence(cfg, 1), make_sequence(cfg, 2)
    first = a.frame(0)
    key_a = a.extra["render"].plan.cache_key
    assert cache.keys() == [key_a]
    background = a.extra["render"].background()
    assert a.extra["render"].background() is background  # built once, then served from the cache
    b.frame(0)
    assert len(cache) == 1 and key_a not in cache  # the bound evicted a's background
    assert (a.frame(0) == first).all()  # rebuilt the same


def test_load_image_is_cached_until_the_file_changes(tmp_path):
    import os

    import cv2
    import numpy as np

    from comet_tracker.data import backgrounds as bg

    path = tmp_path / "ground.png"
    cv2.imwrite(str(path), np.full((8, 8, 3), 10, np.uint8))
    one = bg.load_image(path)
    assert bg.load_image(path) is one and not one.flags.writeable
    cv2.imwrite(str(path), np.full((8, 8, 3), 200, np.uint8))
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a new modification time
    two = bg.load_image(path)
    assert two is not one and int(two[0, 0, 0]) == 200


def test_noise_fields_are_shared_and_read_only():
    from comet_tracker.data import backgrounds as bg

    f = bg.noise_field(20, 30)
    assert bg.noise_field(20, 30) is f and f.shape == (20, 30, 3) and not f.flags.writeable
    s = bg.smooth_noise_field(20, 30, 1.5)
    assert bg.smooth_noise_field(20, 30, 1.5) is s and s.dtype == f.dtype
