"""The command line: bad input exits 2 with one line naming the field; runs are reproducible."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import MARKER, fails_with, marker_policy, name_policy

from wbloc.cli import main
from wbloc.experiments import SCENARIO_DIR


@pytest.mark.parametrize("edit,needles", [
    (("field", "alpah", "0.1"), ("field.alpah", "unknown key", "alpha")),
    (("field", "alpha", '"fast"'), ("field.alpha", "expected a number")),
    (("field", "alpha", "-1.0"), ("field.alpha", "must be > 0")),
    (("run", "trials", "0"), ("run.trials", ">= 1")),
    (("target", "image", '"missing.png"'), ("target.image", "missing.png")),
    (("field", "solver", '"magic"'), ("field.solver", "'explicit'", "'dct'")),
    (("robot", "lengths", "[]"), ("robot", "lengths")),
    (("control", "weighting", "1"), ("control.weighting", "'local'")),
    (("field", "alpha", "inf"), ("field.alpha", "finite")),
    (("field", "beta", "nan"), ("field.beta", "finite")),
    (("target", "image", '"x.png"\nlower = [0.0]'), ("target.lower", "2 values")),
    (("", "name", '"../elsewhere"'), ("name", "output folder")),
])
def test_bad_scenario_exits_2_naming_the_field(small_scenario, tmp_path, capsys, edit, needles) -> None:
    path = small_scenario("planar_x", edit)
    fails_with(capsys, ["check", str(path)], *needles)
    out = tmp_path / "out"
    fails_with(capsys, ["run", str(path), "--out", str(out)], *needles)
    assert not out.exists()


def test_malformed_toml_and_missing_file(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("kind = 'planar'\n[grid\n")
    fails_with(capsys, ["check", str(bad)], "malformed TOML")
    fails_with(capsys, ["check", str(tmp_path / "nope.toml")], "cannot read")


def test_bad_arguments_exit_2(small_scenario, tmp_path, capsys) -> None:
    path = small_scenario("planar_x")
    out = tmp_path / "out"
    fails_with(capsys, ["run", str(path), "--out", str(out), "--variant", "bogus"], "--variant", "bogus", "active")
    fails_with(capsys, ["run", str(path), "--out", str(out), "--trials", "0"], "--trials")
    fails_with(capsys, ["run", str(path), "--out", str(out), "--trials", "x"], "--trials")
    fails_with(capsys, ["run", str(path), "--out", str(out), "--workers", "0"], "--workers")
    example = Path(__file__).parents[1] / "examples" / "greedy_policy.py"
    fails_with(capsys, ["run", str(path), "--out", str(out), "--variant", "smc", "--policy", f"{example}:make_policy"],
               "--policy", "baselines")
    assert not out.exists()


def test_cli_process_prints_no_traceback(small_scenario) -> None:
    path = small_scenario("planar_x", ("field", "sigma", "0"))
    proc = subprocess.run([sys.executable, "-m", "wbloc", "check", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "field.sigma" in proc.stderr


def test_a_module_a_scenario_names_is_refused_as_a_file_is(small_scenario, tmp_path) -> None:
    """``python -m wbloc`` in a folder finds the folder's modules: ``marker_module:make`` is that folder's file."""
    marker_policy(tmp_path, "marker_module.py")
    path = name_policy(small_scenario("planar_x"), 0, "marker_module:make")
    check = [sys.executable, "-m", "wbloc", "check", path.name]
    refused = subprocess.run(check, cwd=tmp_path, capture_output=True, text=True)
    assert refused.returncode == 2 and "variants[0].policy" in refused.stderr, refused.stderr
    assert "the module marker_module" in refused.stderr and not (tmp_path / MARKER).exists()
    allowed = subprocess.run([*check, "--allow-policy-code"], cwd=tmp_path, capture_output=True, text=True)
    assert allowed.returncode == 0 and (tmp_path / MARKER).exists(), allowed.stderr


def test_bundled_scenarios_are_valid(capsys) -> None:
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        assert main(["check", str(path)]) == 0, capsys.readouterr().err


def test_same_seed_gives_identical_records(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x")
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert main(["run", str(path), "--out", str(a), "--quiet"]) == 0
    assert main(["run", str(path), "--out", str(b), "--quiet"]) == 0
    assert main(["run", str(path), "--out", str(c), "--quiet", "--seed", "1"]) == 0
    assert (a / "trials.jsonl").read_bytes() == (b / "trials.jsonl").read_bytes()
    assert (a / "trials.jsonl").read_bytes() != (c / "trials.jsonl").read_bytes()


def test_run_writes_records_curves_summary_and_figures(small_scenario, tmp_path, capsys) -> None:
    path = small_scenario("planar_gmm", steps=12, trials=3)
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--variant", "single", "--variant", "active"]) == 0
    assert "active" in capsys.readouterr().out
    records = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert {(r["variant"], r["trial"]) for r in records} == {(v, t) for v in ("single", "active") for t in range(3)}
    for r in records:
        assert {"variant", "trial", "seed", "ergodic_final"} <= set(r) and 0 < r["ergodic_final"] <= 1
    # the same start configuration for every variant of a trial
    q0 = {(r["trial"], r["variant"]): r["q0"] for r in records}
    assert all(q0[(t, "single")] == q0[(t, "active")] for t in range(3))
    with np.load(out / "curves.npz") as z:
        assert z["active"].shape == (3, 12)
        np.testing.assert_allclose(z["active"][:, -1], [r["ergodic_final"] for r in records
                                                        if r["variant"] == "active"])
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["variants"]) == {"single", "active"}
    for name in ("ergodicity.png", "ergodicity.pdf", "trajectories.png"):
        assert (out / name).stat().st_size > 1000
    # a second run into the same directory must not clobber it
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    assert main(["plot", str(out)]) == 0


def test_duplicate_link_in_a_variant_is_refused(small_scenario, capsys) -> None:
    path = small_scenario("planar_x")
    text = path.read_text().replace("active_links = [3]", "active_links = [3, 3]")
    path.write_text(text)
    fails_with(capsys, ["check", str(path)], "variants[2]", "twice")
    fails_with(capsys, ["bench", "--startup", "--realtime", "1"], "--startup", "--realtime")


def test_explicit_heat_step_that_would_not_finish_is_refused(small_scenario, capsys) -> None:
    path = small_scenario("cube_kinematic", ("field", "alpha", "1.0"))  # 1200 substeps per tick
    fails_with(capsys, ["check", str(path)], "field.alpha", "substeps", "dct")


def test_bench_json_is_one_clean_object() -> None:
    """``wbloc bench --json`` prints only JSON on stdout (PyBullet's C-level prints silenced), fast == reference."""
    for args, keys in [
        (["--steps", "12", "--repeats", "1"],
         {"wholebody_steps_per_s", "ee_steps_per_s", "reference_wholebody_steps_per_s", "smc_wholebody_steps_per_s",
          "agents", "grid"}),
        (["--realtime", "0.5", "--repeats", "1"],
         {"realtime_factor", "explorer_us_per_tick", "rest_us_per_tick", "physics_us_per_tick"}),
    ]:
        done = subprocess.run([sys.executable, "-m", "wbloc", "bench", "--json", *args],
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        result = json.loads(done.stdout)
        assert keys <= result.keys()
    assert result["environment_detections"] == 0 and result["agents"] == 800
    assert 0 < result["physics_us_per_tick"] < result["rest_us_per_tick"]  # the PyBullet steps are part of the rest
    # the physics floor replays the trial's commands alone: cheaper than the trial, and what the ratio says
    assert 0 < result["floor_us_per_tick"] and result["ratio_to_floor"] > 1
    assert result["floor_realtime_factor"] > result["realtime_factor"]


def test_a_scenario_given_as_a_pipe_is_read_once_and_copied_exactly(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_gmm", ("", "name", '"piped"'), steps=5, trials=1)
    out = tmp_path / "out"
    done = subprocess.run(["bash", "-c", f'"{sys.executable}" -m wbloc run <(cat "{path}") --out "{out}" --quiet'],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (out / "scenario.toml").read_bytes() == path.read_bytes()
    assert main(["run", str(out / "scenario.toml"), "--out", str(out), "--quiet", "--resume"]) == 0


def test_a_reader_that_goes_away_ends_the_command_quietly(small_scenario) -> None:
    path = small_scenario("planar_x")
    proc = subprocess.Popen([sys.executable, "-m", "wbloc", "check", str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # as `wbloc check f.toml | head -0` does
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 141 and err == ""


def _wbloc(*argv: str, cwd) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "wbloc", *argv], capture_output=True, text=True, timeout=600, cwd=cwd)
    assert done.returncode == 0, done.stderr
    return done


def test_every_command_succeeds_end_to_end(small_scenario, tmp_path) -> None:
    """``--version``, ``check`` (the built-in scenario by default), ``run``, ``plot``, ``sweep`` and ``bench``
    (``--startup`` too) in their own processes: exit 0, and what they print names what they wrote."""
    from wbloc import __version__

    assert _wbloc("--version", cwd=tmp_path).stdout.strip() == f"wbloc {__version__}"
    assert _wbloc("check", cwd=tmp_path).stdout.startswith(f"{SCENARIO_DIR / 'localization.toml'}: ok (localization")
    path = small_scenario("planar_x", steps=6, trials=2)
    for command in (["run", str(path), "--out", "run", "--quiet", "--variant", "single", "--variant", "active"],
                    ["plot", "run"]):
        printed = _wbloc(*command, cwd=tmp_path).stdout.splitlines()
        named = printed[-1].removeprefix("figures: ").split(" (")[0].split(", ")
        written = sorted(p.name for p in (tmp_path / "run").glob("*.png"))
        assert sorted(name.removeprefix("run/") for name in named) == written and len(written) >= 3
        assert not (tmp_path / "run" / ".lock").exists()
    done = _wbloc("sweep", str(path), "--param", "field.sigma=0.02,0.03", "--trials", "2", "--variant", "single",
                  "--variant", "active", "--out", "sweep", "--quiet", cwd=tmp_path)
    assert "2 points in sweep/points" in done.stdout and (tmp_path / "sweep" / "sweep.csv").exists()
    assert not list((tmp_path / "sweep").rglob(".lock"))
    done = _wbloc("bench", "--repeats", "1", "--steps", "5", "--threads", "2", cwd=tmp_path)
    assert "fast and reference q_dot agree" in done.stdout
    assert "x (1 thread, as the reference), " in done.stdout and "x (2 threads)" in done.stdout
    done = _wbloc("bench", "--startup", "--repeats", "1", cwd=tmp_path)
    assert "start-up to the first trial (trial 0 of links5-7" in done.stdout
    assert "to the first trial" in done.stdout.splitlines()[-2] and "(goal: at most 5 s: " in done.stdout


def test_workers_default_to_the_cores_the_process_may_use() -> None:
    """--workers' default: the CPU affinity's count (a taskset of one core gives 1), or $WBLOC_WORKERS."""
    env = {k: v for k, v in os.environ.items() if k != "WBLOC_WORKERS"}
    code = ("import os, sys; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))}) if sys.argv[1] == 'one' else None; "
            "from wbloc.cli import default_workers; print(default_workers())")
    counts = [subprocess.run([sys.executable, "-c", code, which], env=env, capture_output=True, text=True,
                             check=True).stdout.strip() for which in ("one", "all")]
    assert counts == ["1", str(len(os.sched_getaffinity(0)))]
    given = subprocess.run([sys.executable, "-c", code, "all"], env={**env, "WBLOC_WORKERS": "3"},
                           capture_output=True, text=True, check=True)
    assert given.stdout.strip() == "3"


@pytest.mark.parametrize("value,needle", [("two", "must be an integer"), ("0", "must be in [1"),
                                          ("100000", "must be in [1")])
def test_a_bad_workers_variable_is_refused_in_one_line(capsys: pytest.CaptureFixture, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch, value: str,
                                                       needle: str) -> None:
    monkeypatch.setenv("WBLOC_WORKERS", value)
    fails_with(capsys, ["run", str(SCENARIO_DIR / "planar_x.toml"), "--out", str(tmp_path / "r")],
               "WBLOC_WORKERS", needle)
    assert not (tmp_path / "r").exists()


def test_set_changes_the_scenario_a_run_stores_and_its_records(small_scenario, tmp_path, capsys) -> None:
    """``--set KEY=VALUE`` is the scenario with that key: the run stores it in run.json, and its records are
    those of a file that says so (here a footprint twice as wide)."""
    path = small_scenario("planar_x", steps=6, trials=2)
    base = ["run", str(path), "--variant", "active", "--quiet"]
    assert main([*base, "--set", "field.sigma=0.02", "--set", "variants.active.agents=12", "--out",
                 str(tmp_path / "set")]) == 0
    stored = json.loads((tmp_path / "set" / "run.json").read_text())["scenario"]
    assert stored["field"]["sigma"] == 0.02 and stored["variants"][0]["agents"] == 12
    edited = small_scenario("planar_x", ("field", "sigma", "0.02"), steps=6, trials=2)
    text = edited.read_text().replace('name = "active"\nactive_links = [3]\nagents = 50\n',
                                      'name = "active"\nactive_links = [3]\nagents = 12\n')
    assert "agents = 12" in text
    edited.write_text(text)
    assert main(["run", str(edited), "--variant", "active", "--quiet", "--out", str(tmp_path / "file")]) == 0
    capsys.readouterr()
    lines = [(tmp_path / d / "trials.jsonl").read_text() for d in ("set", "file")]
    assert lines[0] == lines[1]


@pytest.mark.parametrize("setting,needles", [
    ("field.sigma", ("--set field.sigma", "KEY=VALUE")),
    ("field.sigma=-1", ("--set field.sigma", "must be >=", "-1.0")),
    ("field.sgima=0.1", ("--set field.sgima", "unknown key", "sigma")),
    ("variants.nope.agents=3", ("--set variants.nope.agents", "unknown variant 'nope'")),
    ("detector.thresholds=[1, 2]", ("--set detector.thresholds", "7")),
    ("sensing.stiction=maybe", ("--set sensing.stiction", "true or false")),
    ("a b=1", ("--set a b", "dotted key")),
    ("run.seed=$(reboot)", ("--set run.seed", "not a TOML value")),
])
def test_a_bad_setting_exits_2_naming_it_and_writes_nothing(setting, needles, capsys, tmp_path) -> None:
    fails_with(capsys, ["run", "--set", setting, "--out", str(tmp_path / "out")], *needles)
    assert not (tmp_path / "out").exists()


def test_the_first_run_after_installing_says_it_compiles(tmp_path, capsys, monkeypatch) -> None:
    """Without numba's cache the kernels are not cached (a fresh install), nor with the cache of other source;
    with it they are; a command run without them says, in one line on stderr, that it compiles."""
    import wbloc.hedac
    from wbloc.hedac._fast import field

    probe = "from wbloc.hedac import kernels_cached; print(kernels_cached())"
    fresh = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                           env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "empty")})
    assert fresh.stdout.strip() == "False"
    assert main(["check", "--set", "world.budget_s=1"]) == 0  # compiles (and caches) the kernels, or loads them
    capsys.readouterr()
    assert wbloc.hedac.kernels_cached()
    monkeypatch.setattr(field._diffuse_serial._cache._cache_file, "_source_stamp", b"another file's")
    assert not wbloc.hedac.kernels_cached()  # the index is stale: its kernels would compile again
    monkeypatch.undo()
    assert main(["check", "--set", "world.budget_s=1"]) == 0
    assert "compiling" not in capsys.readouterr().err
    monkeypatch.setattr(wbloc.hedac, "kernels_cached", lambda threads=1: False)
    assert main(["check", "--set", "world.budget_s=1"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("wbloc: compiling the kernels")


def test_settings_apply_together_and_a_table_or_a_second_line_is_refused(capsys, tmp_path) -> None:
    """Settings are validated together (a box moved by its two corners), a later one of the same key wins, and
    a whole table or a value spanning lines is refused in one line."""
    from wbloc.cli import with_settings
    from wbloc.experiments.scenario import load_scenario

    scenario = load_scenario(SCENARIO_DIR / "localization.toml")
    moved = with_settings(scenario, ["target.lower=[0.3, -0.2, 0.62]", "target.upper=[0.6, 0.2, 0.72]",
                                     "ball.friction=0.2", "ball.friction=0.3"])  # lower alone: above upper
    assert moved.target.lower == (0.3, -0.2, 0.62) and moved.ball.friction == 0.3
    fails_with(capsys, ["check", "--set", "sensing={stiction=false}"], "--set sensing", "one by one")
    fails_with(capsys, ["check", "--set", "field.sigma=0.01\nx=1"], "--set", "one line")


def test_resume_needs_the_settings_the_run_was_made_with(small_scenario, tmp_path, capsys) -> None:
    """--resume of a run made with --set compares the scenario as run: the same settings resume, others are
    refused in one line, exit 2, nothing written."""
    path = small_scenario("planar_x", steps=6, trials=2)
    base = ["run", str(path), "--variant", "single", "--quiet", "--out", str(tmp_path / "run")]
    assert main([*base, "--set", "field.sigma=0.02"]) == 0
    before = (tmp_path / "run" / "trials.jsonl").read_bytes()
    assert main([*base, "--set", "field.sigma=0.02", "--resume"]) == 0
    capsys.readouterr()
    fails_with(capsys, [*base, "--resume"], "--resume")
    assert (tmp_path / "run" / "trials.jsonl").read_bytes() == before
