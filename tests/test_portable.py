"""Norms whose bits do not depend on the CPU (wbloc.portable)."""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import cpu_records
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wbloc.cache import CACHE_VARIABLE
from wbloc.portable import distance, norm, solve_spd3

def ulps_apart(a: float, b: float) -> int:
    """How many doubles lie between ``a`` and ``b`` (0: the same bits)."""
    def ordered(x: float) -> int:
        bits = struct.unpack("<q", struct.pack("<d", x))[0]
        return bits if bits >= 0 else -(bits & 0x7FFFFFFFFFFFFFFF)
    return abs(ordered(a) - ordered(b))


finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
vectors = st.lists(finite, min_size=1, max_size=7)


@given(vectors)
def test_norm_is_the_sum_of_squares_in_index_order(v: list[float]) -> None:
    total = 0.0
    for x in v:
        total = total + x * x
    assert norm(v) == math.sqrt(total)
    assert norm(np.array(v)) == norm(v)  # numpy scalars give the same bits as Python floats
    assert ulps_apart(norm(v), float(np.linalg.norm(v))) <= 4  # BLAS's ddot may order and fuse otherwise


#: Components whose squares (and sums of squares) stay normal doubles: scaling them by 4 is exact.
unscaled = st.one_of(st.just(0.0), st.floats(min_value=1e-150, max_value=1e3),
                     st.floats(min_value=-1e3, max_value=-1e-150))


@given(st.lists(unscaled, min_size=1, max_size=7))
def test_norm_scales_exactly_by_powers_of_two(v: list[float]) -> None:
    assert norm([4.0 * x for x in v]) == 4.0 * norm(v)


@given(st.lists(st.tuples(finite, finite), min_size=3, max_size=3))
def test_distance_is_symmetric_and_zero_on_itself(pairs: list[tuple[float, float]]) -> None:
    a, b = [p[0] for p in pairs], [p[1] for p in pairs]
    assert distance(a, b) == distance(b, a)
    assert distance(a, a) == 0.0
    assert distance(a, b) == norm([x - y for x, y in zip(a, b, strict=True)])


def test_solve_spd3_solves_and_matches_lapack() -> None:
    rng = np.random.default_rng(0)
    jp = rng.normal(size=(500, 3, 7)) * rng.uniform(1e-3, 1.0, size=(500, 3, 1))
    a = np.einsum("mij,mkj->mik", jp, jp) + 1e-9 * np.eye(3)
    b = rng.normal(size=(500, 3))
    x = solve_spd3(a, b)
    np.testing.assert_allclose(np.einsum("mij,mj->mi", a, x), b, rtol=0, atol=1e-9 * np.abs(b).max())
    np.testing.assert_allclose(x, np.linalg.solve(a, b[:, :, None])[:, :, 0], rtol=1e-8)


def _numpy_simd_targets() -> tuple[str, ...]:
    """The SIMD targets numpy may dispatch to at run time (numpy 2 names them X86_V3, X86_V4, ...)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__
    except ImportError:
        return ()
    return tuple(__cpu_dispatch__)


def test_records_do_not_depend_on_the_cpus_kernels() -> None:
    """The same trials in a process whose OpenBLAS kernels are an older CPU's and whose numpy SIMD loops stop at
    AVX2 (their exp and log differ from AVX-512's in the last bit) give the same records, to the bit, a belief
    variant's too (its particles are redrawn from weights: a last-bit difference would pick others)."""
    env = {**os.environ, "OPENBLAS_CORETYPE": "Nehalem", CACHE_VARIABLE: ""}  # its own distance grids
    if "X86_V4" in _numpy_simd_targets():
        env["NPY_DISABLE_CPU_FEATURES"] = "X86_V4"
    other = subprocess.run([sys.executable, str(Path(__file__).parent / "cpu_records.py")], env=env,
                           capture_output=True, text=True, timeout=900, check=True)
    assert [json.loads(line) for line in other.stdout.splitlines()] == cpu_records.records()


@pytest.mark.slow
def test_records_do_not_depend_on_the_cpu_numba_compiles_for(tmp_path: Path) -> None:
    """The same trials compiled by numba for an AVX2 CPU (Haswell) instead of this one: the same records."""
    env = {**os.environ, "NUMBA_CPU_NAME": "haswell", "NUMBA_CACHE_DIR": str(tmp_path), CACHE_VARIABLE: ""}
    other = subprocess.run([sys.executable, str(Path(__file__).parent / "cpu_records.py")], env=env,
                           capture_output=True, text=True, timeout=1800, check=True)
    assert [json.loads(line) for line in other.stdout.splitlines()] == cpu_records.records()
