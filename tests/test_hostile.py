"""Hostile input, class by class: every case ends in one stderr line naming the field, exit status 2
and nothing created, within seconds. Commands run in a long-lived command-line process
(``cli_server.py``) so that a hang or a crash fails the case instead of the test run."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from conftest import MARKER, edit_toml, keeps_contract, marker_policy, name_policy, png_claiming, save_into

from wbloc import RunDir, load_scenario
from wbloc.experiments import SCENARIO_DIR


def _scenario(folder: Path, name: str, *edits: tuple[str, str, str], steps: int = 4) -> Path:
    """A short copy of a bundled scenario in ``folder`` (with its image), edited."""
    shutil.copy(SCENARIO_DIR / "x.png", folder / "x.png")
    text = edit_toml((SCENARIO_DIR / f"{name}.toml").read_text(), "run", "steps", str(steps))
    for section, key, value in edits:
        text = edit_toml(text, section, key, value)
    path = folder / "s.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------- the scenario file itself
def _nested(depth: int) -> str:
    return 'kind = "planar"\nx = ' + "[" * depth + "]" * depth + "\n"


SCENARIO_FILES: dict[str, tuple[Callable[[Path], None], str]] = {
    "fifo-nobody-writes": (lambda p: os.mkfifo(p), "pipe"),
    "directory": (lambda p: p.mkdir(), "directory"),
    "link-to-dev-zero": (lambda p: p.symlink_to("/dev/zero"), "device"),
    "missing": (lambda p: None, "cannot read"),
    "link-loop": (lambda p: p.symlink_to(p.name), "cannot read"),
    "empty": (lambda p: p.write_bytes(b""), "kind: missing"),
    "not-utf8": (lambda p: p.write_bytes(b'kind = "planar"\n# \xff\xfe\n'), "UTF-8"),
    "nul-bytes": (lambda p: p.write_bytes(b'kind = "pla\0nar"\n'), "malformed TOML"),
    "larger-than-1MB": (lambda p: p.write_text("# " + "x" * 1_100_000 + "\n"), "larger than"),
    "arrays-nested-1e5-deep": (lambda p: p.write_text(_nested(100_000)), "nested too deeply"),
    "arrays-nested-50-deep": (lambda p: p.write_text(_nested(50)), "x: unknown key"),
    "dotted-key-of-1e5-parts": (lambda p: p.write_text("a." * 100_000 + "b = 1\n"), "dotted key"),
    "inline-tables-5000-deep": (lambda p: p.write_text("x = " + "{a = " * 5000 + "1" + "}" * 5000), "nested"),
    "integer-of-5000-digits": (lambda p: p.write_text("x = 1" + "0" * 5000 + "\n"), "malformed TOML"),
    "binary-garbage": (lambda p: p.write_bytes(bytes(range(256)) * 4), "UTF-8"),
    "tables-missing": (lambda p: p.write_text("kind = 5\n"), "missing (required)"),
}


@pytest.mark.parametrize("case", SCENARIO_FILES)
def test_scenario_file_kinds(cli, tmp_path, case) -> None:
    make, needle = SCENARIO_FILES[case]
    make(tmp_path / "s.toml")
    keeps_contract(cli, ["check", "s.toml"], tmp_path, needle, timeout=30)
    if case != "fifo-nobody-writes":  # the same few seconds of waiting for a writer again
        keeps_contract(cli, ["run", "s.toml", "--out", "out", "--quiet"], tmp_path, needle, timeout=30)


# ---------------------------------------------------------------- target images and arrays
def _npy(folder: Path, array: np.ndarray) -> None:
    save_into(folder / "t.npy", np.save, array, allow_pickle=True)


TARGET_FILES: dict[str, tuple[str, Callable[[Path], None], str]] = {
    "image-fifo": ("image", lambda d: os.mkfifo(d / "t.png"), "pipe"),
    "image-directory": ("image", lambda d: (d / "t.png").mkdir(), "directory"),
    "image-link-to-dev-zero": ("image", lambda d: (d / "t.png").symlink_to("/dev/zero"), "device"),
    "image-missing": ("image", lambda d: None, "cannot read"),
    "image-empty": ("image", lambda d: (d / "t.png").write_bytes(b""), "not a readable image"),
    "image-text": ("image", lambda d: (d / "t.png").write_text("not a picture"), "not a readable image"),
    "image-truncated": ("image", lambda d: (d / "t.png").write_bytes((SCENARIO_DIR / "x.png").read_bytes()[:300]),
                        "not a readable image"),
    "image-claims-30000x30000": ("image", lambda d: (d / "t.png").write_bytes(png_claiming(30000, 30000)), "pixels"),
    "image-claims-10000x10000": ("image", lambda d: (d / "t.png").write_bytes(png_claiming(10000, 10000)), "pixels"),
    "image-claims-6000x6000": ("image", lambda d: (d / "t.png").write_bytes(png_claiming(6000, 6000)), "pixels"),
    "image-all-white": ("image", lambda d: (d / "t.png").write_bytes(_whitepng_claiming()), "zero everywhere"),
    "array-npz": ("npy", lambda d: save_into(d / "t.npy", np.savez, a=np.ones((100, 100))), ".npz"),
    "array-strings": ("npy", lambda d: _npy(d, np.full((100, 100), "a")), "real numbers"),
    "array-complex": ("npy", lambda d: _npy(d, np.ones((100, 100)) * (1 + 1j)), "real numbers"),
    "array-objects": ("npy", lambda d: _npy(d, np.full((100, 100), None, dtype=object)), "real numbers"),
    "array-structured": ("npy", lambda d: _npy(d, np.zeros((100, 100), dtype=[("a", float)])), "real numbers"),
    "array-wrong-shape": ("npy", lambda d: _npy(d, np.ones((10, 10))), "shape"),
    "array-3d": ("npy", lambda d: _npy(d, np.ones((100, 100, 1))), "shape"),
    "array-nan": ("npy", lambda d: _npy(d, np.where(np.eye(100) > 0, np.nan, 1.0)), "finite"),
    "array-negative": ("npy", lambda d: _npy(d, -np.ones((100, 100))), "non-negative"),
    "array-of-1e308": ("npy", lambda d: _npy(d, np.full((100, 100), 1e308)), "overflows"),
    "array-zeros": ("npy", lambda d: _npy(d, np.zeros((100, 100))), "zero everywhere"),
    "array-truncated": ("npy", lambda d: (d / "t.npy").write_bytes(_npy_bytes(np.ones((100, 100)))[:500]), "array"),
    "array-header-claims-1e18-cells": ("npy", lambda d: (d / "t.npy").write_bytes(_huge_npy_header()), "shape"),
    "array-text": ("npy", lambda d: (d / "t.npy").write_text("1 2 3"), "array"),
    "array-fifo": ("npy", lambda d: os.mkfifo(d / "t.npy"), "pipe"),
}


def _npy_bytes(array: np.ndarray) -> bytes:
    import io
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _huge_npy_header() -> bytes:
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000, 1000000000), }"
    header += " " * (63 - (len(header) + 10) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + b"\0" * 64


def _whitepng_claiming() -> bytes:
    import io

    from PIL import Image
    buffer = io.BytesIO()
    Image.new("L", (8, 8), 255).save(buffer, format="png")
    return buffer.getvalue()


@pytest.mark.parametrize("case", TARGET_FILES)
def test_target_file_kinds(cli, tmp_path, case) -> None:
    kind, make, needle = TARGET_FILES[case]
    key, name = ("image", "t.png") if kind == "image" else ("array", "t.npy")
    _scenario(tmp_path, "planar_x", ("target", "kind", f'"{kind}"'), ("target", key, f'"{name}"'))
    make(tmp_path)
    keeps_contract(cli, ["check", "s.toml"], tmp_path, f"target.{key}", needle, timeout=30)


def test_an_image_target_on_a_3d_grid(cli, tmp_path) -> None:
    _scenario(tmp_path, "cube_kinematic", ("target", "kind", '"image"'), ("target", "image", '"x.png"'))
    keeps_contract(cli, ["check", "s.toml"], tmp_path, "target.image", "2-D grid")


# ---------------------------------------------------------------- numbers at and beyond their bounds
HUGE = "1" + "0" * 400
EXTREMES = [
    ("planar_x", "grid", "cell", v, "grid.cell") for v in ("1e200", "1e-200", HUGE, "nan", "inf", "-1.0", "0", "true")
] + [
    ("planar_x", "field", "alpha", v, "field.alpha") for v in ("1e308", "-inf", "1e-400", "-0.0")
] + [
    ("planar_x", "field", "sigma", "1e-300", "field.sigma"),
    ("planar_x", "field", "beta", "1e300", "field.beta"),
    ("planar_x", "run", "dt", "1e-300", "run.dt"),
    ("planar_x", "run", "steps", "1000000000000", "run.steps"),
    ("planar_x", "run", "steps", HUGE, "run.steps"),
    ("planar_x", "run", "trials", "1000000000000", "run.trials"),
    ("planar_x", "run", "seed", HUGE, "run.seed"),
    ("planar_x", "run", "seed", "-1", "run.seed"),
    ("planar_x", "grid", "shape", "[100000, 100000]", "grid.shape[0]"),
    ("planar_x", "grid", "shape", "[100, 100, 100]", "grid"),
    ("planar_x", "grid", "shape", "[[100], [100]]", "grid.shape[0]"),
    ("planar_x", "grid", "lower", "[1e308, 0.0]", "grid.lower[0]"),
    ("planar_x", "grid", "lower", "[0.0]", "grid"),
    ("planar_x", "robot", "lengths", "[1e308, 1e308, 1e308]", "robot.lengths[0]"),
    ("planar_x", "robot", "lengths", "[" + ", ".join(["0.1"] * 30) + "]", "robot.lengths"),
    ("planar_x", "robot", "base", "[1e300, 0.0]", "robot.base[0]"),
    ("planar_x", "robot", "base", "[30.0, 30.0]", "grid"),
    ("planar_x", "robot", "velocity", "1e308", "robot.velocity"),
    ("planar_x", "control", "speed", "1e308", "control.speed"),
    ("planar_x", "control", "moment_scale", "1e-320", "control.moment_scale"),
    ("planar_x", "control", "stall_s", "-1.0", "control.stall_s"),
    ("planar_x", "control", "stall_m", "0", "control.stall_m"),
    ("planar_x", "control", "retreat_s", "1e9", "control.retreat_s"),
    ("planar_x", "control", "stall_s", "0.001", "control.stall_s"),  # under two ticks
    ("planar_gmm", "target", "weights", "[1e308, 1e308]", "target.weights[0]"),
    ("planar_gmm", "target", "sigmas", "[[1e-300, 0.1], [0.1, 0.1]]", "target.sigmas[0][0]"),
    ("planar_gmm", "target", "means", "[[1e308, 0.5], [0.5, 0.5]]", "target.means[0][0]"),
    ("planar_gmm", "target", "means", "[[0.5], [0.5, 0.5]]", "target.means"),
    ("cube_kinematic", "variants", "agents", "100000", "variants[1].agents"),
    ("localization", "world", "budget_s", "1e12", "world.budget_s"),
    ("localization", "world", "physics_hz", "1e9", "world.physics_hz"),
    ("localization", "ball", "radius", "1e308", "ball.radius"),
    ("localization", "ball", "mass", "1e-300", "ball.mass"),
    ("localization", "ball", "position", "[nan, 0.0, 0.3]", "ball.position[0]"),
    ("localization", "ball", "position", "[0.5, 0.0]", "ball.position"),
    ("localization", "detector", "thresholds", "[1e308]", "detector.thresholds"),
    ("localization", "detector", "thresholds", "[0.1, 0.1]", "detector.thresholds"),
    ("localization", "detector", "noise_std", "inf", "detector.noise_std"),
    ("localization", "robot", "base", "[0.0, 0.0, 1e300]", "robot.base[2]"),
    ("localization", "belief", "probe_pass_m", "0.04", "belief.probe_pass_m"),  # the standoff: no back-off
    ("localization", "belief", "probe_speed_m_s", "0.0", "belief.probe_speed_m_s"),
]


@pytest.mark.parametrize("name,section,key,value,field", EXTREMES,
                         ids=[f"{n}-{k}={v[:12]}" for n, _, k, v, _ in EXTREMES])
def test_numeric_extremes(cli, tmp_path, name, section, key, value, field) -> None:
    if section == "variants":  # the first [[variants]] table that has the key
        text = (SCENARIO_DIR / f"{name}.toml").read_text().replace("agents = 800", f"agents = {value}", 1)
        shutil.copy(SCENARIO_DIR / "x.png", tmp_path / "x.png")
        (tmp_path / "s.toml").write_text(text)
    else:
        _scenario(tmp_path, name, (section, key, value))
    keeps_contract(cli, ["check", "s.toml"], tmp_path, field, timeout=30)


# ---------------------------------------------------------------- set-ups no trial can start from
def _ball_in_the_way(folder: Path) -> None:
    _scenario(folder, "localization", ("target", "lower", "[0.40, -0.05, 0.30]"),
              ("target", "upper", "[0.50, 0.05, 0.40]"), ("ball", "position", "[0.45, 0.0, 0.35]"),
              ("ball", "radius", "0.046"))


IMPOSSIBLE: dict[str, tuple[Callable[[Path], None], str]] = {  # the first two take seconds each
    "planar-grid-too-small-for-a-start": (lambda d: _scenario(d, "planar_x", ("grid", "shape", "[2, 2]")),
                                          "grid: no valid start configuration"),
    "planar-box-out-of-reach": (lambda d: _scenario(d, "planar_x", ("grid", "lower", "[5.0, 5.0]")),
                                "beyond its reach"),
    "panda-box-out-of-reach": (lambda d: _scenario(d, "cube_kinematic", ("grid", "lower", "[1.0, 1.0, 1.0]")),
                               "out of the Panda's reach"),
    "fixed-ball-in-the-way-of-every-start": (_ball_in_the_way, "ball.position"),
    "no-place-for-a-large-ball": (lambda d: _scenario(d, "localization", ("ball", "radius", "0.2")), "ball.radius"),
    "gui-without-a-display": (lambda d: _scenario(d, "localization", ("world", "gui", "true")), "world.gui"),
}


@pytest.mark.parametrize("case", IMPOSSIBLE)
def test_impossible_set_ups_are_found_by_check(cli, tmp_path, case) -> None:
    make, needle = IMPOSSIBLE[case]
    make(tmp_path)
    keeps_contract(cli, ["check", "s.toml"], tmp_path, needle, timeout=60)
    if case not in ("planar-grid-too-small-for-a-start", "fixed-ball-in-the-way-of-every-start"):
        keeps_contract(cli, ["run", "s.toml", "--out", "out", "--quiet"], tmp_path, needle, timeout=60)


# ---------------------------------------------------------------- code a scenario names
def _naming_code(folder: Path, name: str = "planar_x", index: int = 1) -> Path:
    """A short scenario whose variant ``index`` runs marker.py:make, a file beside it whose import leaves a mark."""
    return name_policy(_scenario(folder, name, ("run", "trials", "1")), index, marker_policy(folder))


WITHOUT_OPT_IN: dict[str, tuple[str, list[str], tuple[str, ...]]] = {
    "check": ("planar_x", ["check", "s.toml"], ("not rehearsed: passive (the other variants are)",)),
    "run": ("planar_x", ["run", "s.toml", "--out", "out", "--quiet"], ()),
    "sweep": ("planar_x", ["sweep", "s.toml", "--param", "field.sigma=0.02,0.03", "--out", "out", "--quiet"], ()),
    "calibrate": ("localization", ["calibrate", "s.toml", "--runs", "1", "--held-out", "0", "--out", "out"], ()),
}


@pytest.mark.parametrize("case", WITHOUT_OPT_IN)
def test_code_a_scenario_names_is_not_imported_without_the_opt_in(cli, tmp_path, case) -> None:
    name, argv, needles = WITHOUT_OPT_IN[case]
    index = 0 if name == "localization" else 1  # calibration explores with the first variant
    _naming_code(tmp_path, name, index)
    keeps_contract(cli, argv, tmp_path, f"variants[{index}].policy", str(tmp_path / "marker.py"),
                   "--allow-policy-code", *needles, timeout=60)  # nothing created: no mark, no run directory
    assert not (tmp_path / MARKER).exists()


def test_code_a_scenario_names_runs_with_the_opt_in(cli, tmp_path) -> None:
    _naming_code(tmp_path)
    assert keeps_contract(cli, ["check", "s.toml", "--allow-policy-code"], tmp_path).status == 0
    assert (tmp_path / MARKER).exists()
    (tmp_path / MARKER).unlink()
    out = keeps_contract(cli, ["run", "s.toml", "--out", "out", "--quiet", "--allow-policy-code"], tmp_path)
    assert out.status == 0 and any(r.variant == "passive" and r.ok for r in RunDir(tmp_path / "out").latest())
    # a new process (the server keeps what it imported, so the run left no mark) redraws without importing it
    plot = subprocess.run([sys.executable, "-m", "wbloc", "plot", "out"], cwd=tmp_path, capture_output=True, text=True)
    assert plot.returncode == 0 and not (tmp_path / MARKER).exists(), plot.stderr


def test_policy_names_the_code_that_runs_instead_of_the_scenarios(cli, tmp_path) -> None:
    path = _naming_code(tmp_path)
    (tmp_path / "mine").mkdir()
    mine = marker_policy(tmp_path / "mine")
    argv = ["run", "s.toml", "--quiet", "--policy"]
    assert keeps_contract(cli, [*argv, f"mine/{mine}", "--out", "mine-out"], tmp_path).status == 0
    assert (tmp_path / "mine" / MARKER).exists() and not (tmp_path / MARKER).exists()
    ran = {r.variant for r in RunDir(tmp_path / "mine-out").latest() if r.ok}
    assert ran == {v.name for v in load_scenario(path).driven_by(str(tmp_path / "mine" / mine)).variants}
    assert all(name.startswith("marker-") for name in ran)  # each named by the policy that drove it


# ---------------------------------------------------------------- command-line arguments
ARGUMENTS = [
    (["run", "s.toml", "--trials", "0"], "--trials"),
    (["run", "s.toml", "--trials", "-5"], "--trials"),
    (["run", "s.toml", "--trials", "1000000000000"], "--trials"),
    (["run", "s.toml", "--trials", "x"], "--trials"),
    (["run", "s.toml", "--seed", "-1"], "--seed"),
    (["run", "s.toml", "--seed", "1" + "0" * 100], "--seed"),
    (["run", "s.toml", "--workers", "0"], "--workers"),
    (["run", "s.toml", "--workers", "1000000"], "--workers"),
    (["run", "s.toml", "--threads", "0"], "--threads"),
    (["run", "s.toml", "--threads", "100000"], "--threads"),
    (["run", "s.toml", "--variant", "bogus"], "--variant"),
    (["run", "s.toml", "--policy", "no_such_module:make"], "--policy"),
    (["run", "s.toml", "--policy", "/dev/zero:make"], "--policy"),
    (["run", "s.toml", "--policy", "fifo.py:make"], "not a regular file"),
    (["run", "s.toml", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
    (["run", "s.toml", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:1", "--scheduler-timeout", "1"],
     "--scheduler"),
    (["run", "s.toml", "--executor", "dask", "--scheduler", "foo://nowhere"], "--scheduler"),
    (["run", "s.toml", "--executor", "dask", "--scheduler", "tcp://127.0.0.1"], "--scheduler"),
    (["run", "s.toml", "--executor", "dask", "--scheduler-timeout", "nan"], "--scheduler-timeout"),
    (["run", "s.toml", "--executor", "dask", "--scheduler-timeout", "-1"], "--scheduler-timeout"),
    (["run", "s.toml", "--executor", "threads"], "--executor"),
    (["bench", "--repeats", "0"], "--repeats"),
    (["bench", "--repeats", "-3"], "--repeats"),
    (["bench", "--steps", "0"], "--steps"),
    (["bench", "--steps", "1000000000"], "--steps"),
    (["bench", "--threads", "0"], "--threads"),
    (["bench", "--realtime", "0"], "--realtime"),
    (["bench", "--realtime", "-1"], "--realtime"),
    (["bench", "--realtime", "nan"], "--realtime"),
    (["bench", "--realtime", "inf"], "--realtime"),
    (["bench", "--realtime", "1e9"], "--realtime"),
    (["calibrate", "s.toml", "--runs", "0"], "--runs"),
    (["calibrate", "s.toml", "--runs", "1000000000"], "--runs"),
    (["calibrate", "s.toml", "--held-out", "-1"], "--held-out"),
    (["calibrate", "s.toml", "--seconds", "inf"], "--seconds"),
    (["calibrate", "s.toml", "--seconds", "nan"], "--seconds"),
    (["calibrate", "s.toml", "--rate", "-1"], "--rate"),
    (["calibrate", "s.toml", "--margin", "0.5"], "--margin"),
    (["calibrate", "s.toml", "--workers", "0"], "--workers"),
    (["calibrate", "--out", "a" * 5000], "--out"),  # the built-in localization scenario
    (["calibrate", "s.toml"], "localization scenario"),
    (["check"], "scenario"),
    (["frobnicate"], "invalid choice"),
]


@pytest.mark.parametrize("argv,needle", ARGUMENTS, ids=[" ".join(a[:1] + a[2:])[:40] for a, _ in ARGUMENTS])
def test_bad_arguments(cli, tmp_path, argv, needle) -> None:
    _scenario(tmp_path, "planar_x")
    os.mkfifo(tmp_path / "fifo.py")  # a policy file nobody writes
    keeps_contract(cli, [*argv, "--out", "out", "--quiet"] if argv[0] == "run" else argv, tmp_path, needle,
                   timeout=60)


# ---------------------------------------------------------------- output and run directories
def _holding(folder: Path, name: str, make: Callable[[Path], object], *extra: str) -> list[str]:
    """An output directory ``o`` that holds one thing, ``name``, made by ``make``."""
    (folder / "o").mkdir()
    make(folder / "o" / name)
    return ["--out", "o", *extra]


RUN_DIRS: dict[str, tuple[Callable[[Path], list[str]], str]] = {
    "out-is-a-file": (lambda d: (d / "f").write_text("mine") and ["--out", "f"], "not a directory"),
    "out-is-dev-null": (lambda d: ["--out", "/dev/null"], "not a directory"),
    "out-under-proc": (lambda d: ["--out", "/proc/self/no/such"], "--out"),
    "out-holds-a-foreign-file": (lambda d: _holding(d, "notes.txt", lambda p: p.write_text("x")),
                                 "holds files but no run"),
    "out-holds-a-foreign-summary": (lambda d: _holding(d, "summary.json", lambda p: p.write_text("{}")),
                                    "holds files but no run"),
    "out-holds-a-symlink-named-scenario": (lambda d: _holding(d, "scenario.toml",
                                                              lambda p: p.symlink_to(d / "victim")),
                                           "holds files but no run"),
    "out-is-a-symlink": (lambda d: (d / "real").mkdir() or (d / "o").symlink_to("real") or ["--out", "o"],
                         "symbolic link"),
    "resume-not-a-run": (lambda d: _holding(d, "x", lambda p: p.write_text(""), "--resume"),
                         "holds files but no run"),
    "resume-run-json-corrupt": (lambda d: _broken_run(d, b"{bad"), "run.json"),
    "resume-run-json-a-list": (lambda d: _broken_run(d, b"[1, 2]"), "run.json"),
    "resume-run-json-nested-1e5": (lambda d: _broken_run(d, b"[" * 100_000), "run.json"),
    "resume-run-json-other-scenario": (lambda d: _broken_run(d, json.dumps(
        {"version": 2, "scenario": {"kind": 3}}).encode()), "run.json"),
    "resume-run-json-version-1-keys-missing": (lambda d: _broken_run(d, b'{"version": 1}'), "run.json"),
    "resume-run-json-is-a-symlink": (lambda d: _linked_run(d), "symbolic link"),
    "resume-run-json-is-a-fifo": (lambda d: _holding(d, "run.json", os.mkfifo, "--resume"), "not a regular file"),
    "lock-is-a-fifo": (lambda d: _holding(d, ".lock", os.mkfifo), "not a regular file"),
    "out-name-too-long": (lambda d: ["--out", "a" * 5000], "too long"),
    "out-component-too-long": (lambda d: ["--out", "a" * 300 + "/b"], "too long"),
}


def _broken_run(folder: Path, meta: bytes) -> list[str]:
    (folder / "o").mkdir()
    (folder / "o" / "run.json").write_bytes(meta)
    return ["--out", "o", "--resume"]


def _linked_run(folder: Path) -> list[str]:
    (folder / "o").mkdir()
    (folder / "elsewhere.json").write_text("{}")
    (folder / "o" / "run.json").symlink_to(folder / "elsewhere.json")
    return ["--out", "o", "--resume"]


@pytest.mark.parametrize("case", RUN_DIRS)
def test_bad_output_directories(cli, tmp_path, case) -> None:
    _scenario(tmp_path, "planar_x", ("run", "trials", "1"))
    make, needle = RUN_DIRS[case]
    extra = make(tmp_path)
    keeps_contract(cli, ["run", "s.toml", "--quiet", *extra], tmp_path, needle, timeout=60)
    assert not (tmp_path / "victim").exists()


def test_a_locked_run_directory_is_refused_and_a_released_one_resumes(cli, tmp_path) -> None:
    _scenario(tmp_path, "planar_x", ("run", "trials", "1"))
    assert cli(["run", "s.toml", "--out", "o", "--quiet"], tmp_path).status == 0
    assert not (tmp_path / "o" / ".lock").exists()  # a finished run leaves no lock
    fd = os.open(tmp_path / "o" / ".lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running batch holds it
        keeps_contract(cli, ["run", "s.toml", "--out", "o", "--quiet", "--resume"], tmp_path, "in use")
    finally:
        os.close(fd)  # as the kernel does when that batch dies
    assert cli(["run", "s.toml", "--out", "o", "--quiet", "--resume"], tmp_path).status == 0


def test_plot_reports_malformed_records_and_damaged_arrays_in_one_line(cli, tmp_path) -> None:
    _scenario(tmp_path, "planar_x_global", ("run", "trials", "2"))
    assert cli(["run", "s.toml", "--out", "o", "--quiet"], tmp_path).status == 0
    records = (tmp_path / "o" / "trials.jsonl").read_text().splitlines()
    records[1] = '{"variant": "active", "trial": -3'
    records[2] = "[" * 100_000
    (tmp_path / "o" / "trials.jsonl").write_text("\n".join(records) + "\n")
    (tmp_path / "o" / ".parts" / "single--0.npz").write_bytes(b"PK\x03\x04 damaged")
    outcome = cli(["plot", "o"], tmp_path)
    assert outcome.status == 0
    assert outcome.stderr.splitlines() == [outcome.stderr.strip()]
    assert "line 2" in outcome.stderr and "and 2 more" in outcome.stderr
    assert cli(["run", "s.toml", "--out", "o", "--quiet", "--resume"], tmp_path).status == 0
    records, bad = RunDir(tmp_path / "o").read_records()
    assert {r.job for r in records} == {(v, t) for v in ("single", "passive", "active") for t in range(2)}
    assert [b.number for b in bad] == [2, 3]  # skipped, kept as they were


def test_plot_of_a_directory_that_is_not_a_run(cli, tmp_path) -> None:
    keeps_contract(cli, ["plot", "."], tmp_path, "not a wbloc run directory")
    keeps_contract(cli, ["plot", "/dev/null"], tmp_path, "not a wbloc run directory")
    keeps_contract(cli, ["plot", "a" * 5000], tmp_path, "too long")


def test_records_that_are_a_fifo_are_refused_not_waited_on(cli, tmp_path) -> None:
    _scenario(tmp_path, "planar_x", ("run", "trials", "1"))
    assert cli(["run", "s.toml", "--out", "o", "--quiet"], tmp_path).status == 0
    (tmp_path / "o" / "trials.jsonl").unlink()
    os.mkfifo(tmp_path / "o" / "trials.jsonl")
    keeps_contract(cli, ["plot", "o"], tmp_path, "not a regular file", timeout=30)
    keeps_contract(cli, ["run", "s.toml", "--out", "o", "--quiet", "--resume"], tmp_path, "not a regular file",
                   timeout=30)
