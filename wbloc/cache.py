"""A per-user disk cache of arrays that take seconds to derive and never change for given inputs (the robot's
signed-distance grids): so that a new process, a batch's worker or the next run starts at once.

An entry is a ``.npz`` (no pickles) named by the SHA-256 of everything its arrays depend on: the wbloc
version, the versions of the libraries that compute them, the source of the functions that do, and the
caller's inputs. So a changed input, library or code is a miss, never a stale hit. The directory is
``$WBLOC_CACHE_DIR``, else ``$XDG_CACHE_HOME/wbloc``, else ``~/.cache/wbloc``; ``WBLOC_CACHE_DIR=""``
turns the cache off. A directory that cannot be written, or an entry that cannot be read, is a miss: the
arrays are computed as without a cache, and an entry is written whole (a temporary file renamed) or not at
all. A loaded array is bit for bit what was computed.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import tempfile
import zipfile
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

import numpy as np

#: The environment variable naming the cache's directory ("" turns it off).
CACHE_VARIABLE = "WBLOC_CACHE_DIR"


def cache_dir() -> Path | None:
    """Where entries are kept, None when the cache is off."""
    named = os.environ.get(CACHE_VARIABLE)
    if named is not None:
        return Path(named) if named else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "wbloc"


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "none"


def digest(parts: list[Any], code: list[Callable], packages: tuple[str, ...]) -> str | None:
    """The key of an entry: ``parts`` (arrays by their bytes, dtype and shape; anything else by its repr), the
    source of the modules defining ``code``, and the versions of wbloc and ``packages``; None (no caching)
    when a module's source cannot be read (an installation without sources)."""
    h = hashlib.sha256()
    for package in ("wbloc", *packages):
        h.update(f"{package}={_version(package)};".encode())
    for fn in code:
        try:
            h.update(inspect.getsource(inspect.getmodule(fn)).encode())
        except (OSError, TypeError):
            return None
    for part in parts:
        if isinstance(part, np.ndarray):
            h.update(f"{part.dtype}{part.shape}".encode())
            h.update(np.ascontiguousarray(part).tobytes())
        else:
            h.update(repr(part).encode())
    return h.hexdigest()


def cached_arrays(name: str, key: str | None, build: Callable[[], dict[str, np.ndarray]],
                  names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The arrays ``names`` that ``build()`` returns, from the entry ``<name>-<key>.npz`` if there is a readable
    one holding them, else computed (and stored, if the directory can be written; not with ``key`` None)."""
    folder = cache_dir()
    if folder is None or key is None:
        return build()
    path = folder / f"{name}-{key[:32]}.npz"
    try:
        with np.load(path, allow_pickle=False) as stored:
            if set(stored.files) == set(names):
                return {k: stored[k] for k in names}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        pass
    arrays = build()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{name}-", suffix=".npz", dir=folder)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass  # an unwritable cache costs the next process the computation, nothing else
    return arrays
