"""The disk cache of derived arrays: a hit is bit for bit what was computed, any change of input is a miss,
and a cache that cannot be used costs nothing but the computation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wbloc import cache
from wbloc.cache import cached_arrays, digest


def _counting() -> tuple[list[int], object]:
    calls: list[int] = []

    def build() -> dict[str, np.ndarray]:
        calls.append(1)
        rng = np.random.default_rng(7)
        return {"a": rng.normal(size=(50, 3)), "n": np.arange(5, dtype=np.int64), "s": np.array(0.005)}

    return calls, build


NAMES = ("a", "n", "s")


def test_a_hit_is_the_computed_arrays_bit_for_bit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(cache.CACHE_VARIABLE, str(tmp_path / "c"))
    calls, build = _counting()
    first = cached_arrays("t", "k" * 64, build, NAMES)
    again = cached_arrays("t", "k" * 64, build, NAMES)
    assert len(calls) == 1
    for name, value in first.items():
        assert again[name].dtype == value.dtype and again[name].tobytes() == value.tobytes()
    assert [p.name for p in (tmp_path / "c").iterdir()] == [f"t-{'k' * 32}.npz"]


def test_a_damaged_entry_is_computed_again_and_replaced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(cache.CACHE_VARIABLE, str(tmp_path))
    calls, build = _counting()
    cached_arrays("t", "d" * 64, build, NAMES)
    entry = next(tmp_path.iterdir())
    entry.write_bytes(entry.read_bytes()[:100])
    assert np.array_equal(cached_arrays("t", "d" * 64, build, NAMES)["n"], np.arange(5))
    assert len(calls) == 2
    cached_arrays("t", "d" * 64, build, NAMES)
    assert len(calls) == 2


def test_an_unusable_or_disabled_cache_only_computes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    calls, build = _counting()
    for setting in (str(blocker / "below"), ""):
        monkeypatch.setenv(cache.CACHE_VARIABLE, setting)
        assert cached_arrays("t", "u" * 64, build, NAMES)["a"].shape == (50, 3)
    assert len(calls) == 2 and blocker.read_text() == "not a directory"
    assert list(tmp_path.iterdir()) == [blocker]


def test_an_entry_without_the_arrays_asked_for_or_without_a_key_is_computed(tmp_path: Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(cache.CACHE_VARIABLE, str(tmp_path))
    calls, build = _counting()
    cached_arrays("t", "m" * 64, build, NAMES)
    assert set(cached_arrays("t", "m" * 64, build, ("a", "n", "s", "extra")).keys()) == set(NAMES)
    assert len(calls) == 2
    cached_arrays("t", None, build, NAMES)
    assert len(calls) == 3 and len(list(tmp_path.iterdir())) == 1


def test_the_key_changes_with_every_input() -> None:
    x = np.zeros(4)
    base = digest([x, 0.005], [digest], ("numpy",))
    assert base == digest([x.copy(), 0.005], [digest], ("numpy",))
    others = [digest([x + 1e-300, 0.005], [digest], ("numpy",)), digest([x, 0.0050001], [digest], ("numpy",)),
              digest([x.astype(np.float32), 0.005], [digest], ("numpy",)), digest([x, 0.005], [digest], ("scipy",)),
              digest([x, 0.005], [cached_arrays, np.zeros], ("numpy",))]
    assert len({base, *others}) == 6


def test_the_robots_distance_grids_from_the_cache_are_the_computed_ones(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from wbloc.experiments import builders
    from wbloc.robots import Panda
    from wbloc.sensing.belief import link_distances

    monkeypatch.setenv(cache.CACHE_VARIABLE, str(tmp_path))
    monkeypatch.setattr(builders, "_DISTANCES", [])
    model = Panda()
    stored = builders.link_distances(model)
    monkeypatch.setattr(builders, "_DISTANCES", [])
    loaded = builders.link_distances(model)
    computed = link_distances(model)
    assert len(list(tmp_path.iterdir())) == 1
    for a, b in zip(loaded, computed):
        assert (a.tobytes() == b.tobytes()) if isinstance(a, np.ndarray) else (a == b and type(a) is type(b))
    assert all(np.array_equal(a, b) for a, b in zip(stored[:4], loaded[:4]))


_KERNEL = '''import numba


@numba.njit(cache=True)
def kernel(x):
    return x * {factor}
'''
_CALL = "import sys; sys.path.insert(0, sys.argv[1]); import kernelmod; kernelmod.kernel(2.0); " \
        "s = kernelmod.kernel.stats; print(kernelmod.kernel(3.0), sum(s.cache_hits.values()), sum(s.cache_misses.values()))"


def test_compiled_kernels_survive_a_reinstall_that_keeps_their_source(tmp_path: Path) -> None:
    """numba (>= 0.68, pyproject's floor) keys its disk cache by a source file's content, not its modification
    time: a file written again with the same bytes (what ``pip install`` of the same wheel does) loads the
    compiled code; other bytes compile again."""
    import os
    import subprocess
    import sys

    source = tmp_path / "kernelmod.py"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}

    def run() -> list[str]:
        return subprocess.run([sys.executable, "-c", _CALL, str(tmp_path)], capture_output=True, text=True,
                              check=True, env=env).stdout.split()

    source.write_text(_KERNEL.format(factor=3))
    assert run()[0] == "9.0"  # compiled and cached
    source.write_text(_KERNEL.format(factor=3))  # reinstalled: a new modification time, the same bytes
    stat = source.stat()
    os.utime(source, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    value, hits, misses = run()
    assert value == "9.0" and int(hits) > 0 and int(misses) == 0
    source.write_text(_KERNEL.format(factor=4))
    os.utime(source, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # same time and size, other bytes
    value, hits, misses = run()
    assert value == "12.0" and int(misses) > 0
