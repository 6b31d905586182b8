"""Opening PyBullet clients: DIRECT by default, without the banner on stdout.

PyBullet prints ``argv[0]=`` to the C-level stdout when a client connects,
which would corrupt machine-readable output (``wbloc bench --json``); the
connection is made with file descriptor 1 pointed at /dev/null.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from types import TracebackType
from typing import Iterator, Self

import pybullet
from pybullet_utils.bullet_client import BulletClient


@contextmanager
def c_stdout_silenced() -> Iterator[None]:
    """Point the C-level stdout at /dev/null for the block (PyBullet's own prints)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def connect(gui: bool = False) -> BulletClient:
    """A new client: DIRECT (headless) unless ``gui``."""
    with c_stdout_silenced():
        return BulletClient(pybullet.GUI if gui else pybullet.DIRECT)


class ClientOwner:
    """Context-manager protocol for objects that hold a PyBullet client: ``with`` closes them."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
