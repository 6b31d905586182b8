"""Shared fixtures: small copies of the bundled scenarios that run in seconds, a long-lived command
line for hostile input, and files of hostile kinds."""

from __future__ import annotations

import os
import re
import shutil
import struct
import zlib
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

from cli_server import CliServer, Outcome
from wbloc.cli import main
from wbloc.experiments import SCENARIO_DIR


def pytest_configure(config: pytest.Config) -> None:
    """Batches run inline unless a test asks for workers (--workers defaults to the cores otherwise)."""
    os.environ["WBLOC_WORKERS"] = "1"


def fails_with(capsys: pytest.CaptureFixture, argv: list[str], *needles: str) -> str:
    """Run the CLI expecting exit status 2 and one stderr line holding every needle."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    return err


def edit_toml(text: str, section: str, key: str, value: str) -> str:
    """Set ``key = value`` inside ``[section]`` ('' for the top level) of a TOML text."""
    header = f"[{section}]\n" if section else ""
    start = text.index(header) + len(header) if section else 0
    end = text.find("\n[", start)
    end = len(text) if end < 0 else end
    body = text[start:end]
    line = re.compile(rf"^{re.escape(key)}\s*=.*$", re.M)
    body = line.sub(f"{key} = {value}", body, count=1) if line.search(body) else f"{key} = {value}\n" + body
    return text[:start] + body + text[end:]


#: What the policy file of :func:`marker_policy` writes beside itself when it is imported.
MARKER = "imported.marker"


def marker_policy(folder: Path, name: str = "marker.py") -> str:
    """Write a policy file into ``folder`` whose import writes :data:`MARKER` beside it (so a test
    sees whether it was imported) and whose ``make`` is the HEDAC explorer; its spec, ``name:make``."""
    (folder / name).write_text("from pathlib import Path\n\nfrom wbloc import Explorer\n\n"
                               f"Path(__file__).with_name({MARKER!r}).write_text('imported')\n"
                               "make = Explorer.from_context\n")
    return f"{name}:make"


def name_policy(path: Path, index: int, policy: str) -> Path:
    """Give variant ``index`` of the scenario file ``path`` the policy ``policy`` (it has none yet)."""
    head, *tables = path.read_text().split("[[variants]]\n")
    tables[index] = f"policy = {policy!r}\n" + tables[index]
    path.write_text("[[variants]]\n".join([head, *tables]))
    return path


@pytest.fixture
def small_scenario(tmp_path: Path) -> Callable[..., Path]:
    """Write a shortened copy of a bundled scenario; edits are (section, key, value) triples."""

    def make(name: str, *edits: tuple[str, str, str], steps: int = 15, trials: int = 2) -> Path:
        for extra in SCENARIO_DIR.glob("*.png"):
            shutil.copy(extra, tmp_path / extra.name)
        text = (SCENARIO_DIR / f"{name}.toml").read_text()
        text = edit_toml(edit_toml(text, "run", "steps", str(steps)), "run", "trials", str(trials))
        for section, key, value in edits:
            text = edit_toml(text, section, key, value)
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        return path

    return make


@pytest.fixture(scope="session")
def cli() -> Iterator[CliServer]:
    """A long-lived command-line process (see cli_server.py): commands run in it, timed out if they hang."""
    server = CliServer()
    yield server
    server.close()


def listing(folder: Path) -> set[str]:
    """Every path under ``folder``, relative to it (symbolic links not followed)."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def keeps_contract(cli: CliServer, argv: list[str], cwd: Path, *needles: str, timeout: float = 60.0) -> Outcome:
    """Run ``argv`` in ``cwd``: exit status 0 with nothing on stderr, or 2 with one line
    ``wbloc: error: ...`` holding every needle and nothing created under ``cwd``."""
    before = listing(cwd)
    outcome = cli(argv, cwd, timeout)
    assert outcome.status in (0, 2), outcome
    if outcome.status == 2:
        lines = outcome.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("wbloc: error: "), outcome.stderr
        for n in needles:
            assert n in lines[0], lines[0]
        assert listing(cwd) == before
    else:
        assert outcome.stderr == "", outcome.stderr
    return outcome


def png_claiming(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` grey pixels, with almost no data."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    header = chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
    return b"\x89PNG\r\n\x1a\n" + header + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def save_into(path: Path, save: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
    """``save(file, *args, **kwargs)`` (numpy.save, numpy.savez) into ``path`` exactly, whatever its suffix."""
    with path.open("wb") as f:
        save(f, *args, **kwargs)


def same_record(now: dict, stored: dict) -> bool:
    """A record (``to_dict()`` through JSON) as an earlier wbloc stored it: every stored field the same, and
    the fields added since unset."""
    return {k: now.get(k) for k in stored} == stored and all(now[k] is None for k in now.keys() - stored.keys())
