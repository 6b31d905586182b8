"""The README's result tables are the stored runs' (docs/results), and the stored runs are today's code's:
trial 0 of each stored run, run again, gives its stored record to the last bit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import same_record
from wbloc.experiments import SCENARIO_DIR
from wbloc.experiments.scenario import load_scenario
from wbloc.experiments.trial import run_trial

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "tools" / "results.py"
RESULTS = ROOT / "docs" / "results"

#: Trial 0 of these (run, variant) pairs reruns in the default suite; every variant of every run in the slow one.
QUICK = [("gmm", "single"), ("gmm", "active"), ("x", "passive"), ("cube", "links5-7"), ("cube", "smc-ee"),
         ("localization", "links5-7"), ("localization", "ee-belief"), ("no-stiction", "links5-7"),
         ("all-off", "links5-7"), ("parts", "links5-7")]


def _stored() -> list[tuple[str, str]]:
    return [(run.name, json.loads(line)["variant"]) for run in sorted(RESULTS.iterdir())
            if (run / "trial0.jsonl").is_file() for line in (run / "trial0.jsonl").read_text().splitlines()]


def _tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, cwd=ROOT)


def test_the_readmes_tables_are_the_stored_runs() -> None:
    done = _tool("check")
    assert done.returncode == 0, done.stderr


def test_a_changed_number_in_a_stored_summary_is_found(tmp_path: Path) -> None:
    results = tmp_path / "results"
    subprocess.run(["cp", "-r", str(RESULTS), str(results)], check=True)
    summary = results / "gmm" / "summary.json"
    data = json.loads(summary.read_text())
    data["variants"]["single"]["ergodic_final_mean"] += 0.01
    summary.write_text(json.dumps(data))
    done = _tool("check", "--results", str(results))
    assert done.returncode == 1
    assert "gmm" in done.stderr and "localization" not in done.stderr


def test_every_stored_run_has_its_command_and_every_table_is_in_the_readme() -> None:
    manifest = json.loads((RESULTS / "runs.json").read_text())
    runs = {p.name for p in RESULTS.iterdir() if p.is_dir()}
    assert runs == set(manifest)
    assert all(m["command"].startswith("wbloc ") and m["seconds"] > 0 for m in manifest.values())
    readme = (ROOT / "README.md").read_text()
    sys.path.insert(0, str(TOOL.parent))
    try:
        import results as tool
    finally:
        sys.path.pop(0)
    for name in tool.TABLES:
        assert f"<!-- results:{name} -->" in readme and f"<!-- /results:{name} -->" in readme


def _rerun(run: str, variant: str) -> None:
    stored = next(json.loads(line) for line in (RESULTS / run / "trial0.jsonl").read_text().splitlines()
                  if json.loads(line)["variant"] == variant)
    table = json.loads((RESULTS / run / "run.json").read_text())["scenario"]
    scenario = load_scenario(table, base_dir=SCENARIO_DIR)
    record = run_trial(scenario, variant, 0)
    assert same_record(json.loads(json.dumps(record.to_dict())), stored)


@pytest.mark.parametrize(("run", "variant"), QUICK)
def test_trial_0_of_a_stored_run_is_todays_record(run: str, variant: str) -> None:
    _rerun(run, variant)


@pytest.mark.slow
@pytest.mark.parametrize(("run", "variant"), [p for p in _stored() if p not in QUICK])
def test_trial_0_of_every_stored_run_is_todays_record(run: str, variant: str) -> None:
    _rerun(run, variant)


def test_the_tool_runs_collects_and_writes_a_table(tmp_path: Path) -> None:
    """End to end on two small planar trials: run, collect, render into a README of one section."""
    results, runs = tmp_path / "results", tmp_path / "runs"
    done = _tool("run", "--only", "gmm", "--trials", "2", "--workers", "1", "--results", str(results),
                 "--runs", str(runs))
    assert done.returncode == 0, done.stderr
    summary = json.loads((results / "gmm" / "summary.json").read_text())
    readme = tmp_path / "README.md"
    readme.write_text("before\n<!-- results:gmm -->\nstale\n<!-- /results:gmm -->\nafter\n")
    assert _tool("check", "--readme", str(readme), "--results", str(results)).returncode == 1
    assert _tool("readme", "--readme", str(readme), "--results", str(results)).returncode == 0
    text = readme.read_text()
    assert text.startswith("before\n") and text.endswith("after\n") and "stale" not in text
    single = summary["variants"]["single"]
    assert f"| single | 2 | {single['ergodic_final_mean']:.3f} +- {single['ergodic_final_std']:.3f}" in text
    assert "--trials 2" in text  # the table names the command that made it
    assert _tool("check", "--readme", str(readme), "--results", str(results)).returncode == 0
