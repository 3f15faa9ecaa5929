"""Every script under experiments/ runs with its smallest arguments, so drift fails loudly.

experiments/benchmarks/common.py read a ``material:`` mapping of config.yaml for months after it
became a config group, and every benchmark silently built another scene (issue 23 item 2). Each
script here runs in a fresh interpreter from the repository root, as its docstring says: a tiny
real run where one exists that writes nothing the repository tracks, else ``--help`` (which
imports it and everything it imports). A script that writes a tracked file runs from a copy of
its folder in a scratch tree. The tests of experiments/ (``test_*.py``) run in the suite itself
(pyproject's testpaths), and the modules that only define functions run through the scripts that
import them. All slow: the whole file takes a minute or two.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(ROOT),
           MPLBACKEND="Agg")

# Each script: the arguments of its smallest run. "--help" where a real run is minutes or more.
# --quick writes to experiments/benchmarks/results/quick/ (git-ignored). "{tmp}" is a scratch folder.
RUNS = {
    "benchmarks/batched_bench.py": ["--help"],
    "benchmarks/eval_bench.py": ["--help"],
    "benchmarks/implicit_bench.py": ["--help"],
    "benchmarks/pareto.py": ["--help"],
    "benchmarks/peer.py": ["--help"],
    "benchmarks/run.py": ["--help"],
    "benchmarks/scale.py": ["--help"],
    "benchmarks/scaling.py": ["--quick"],  # builds common.thesis_model's scene, single and batched (~30 s)
    "benchmarks/solver.py": ["--help"],
    "benchmarks/sweep.py": ["--help"],
    "calibration/recalibrate.py": ["--help"],
    "calibration/remeasure.py": ["--help"],
    "calibration/search.py": ["--help"],
    "calibration/scenarios_table.py": [],  # reads outputs/thesis/ (a header only when absent)
    "convergence/run.py": ["--ns", "4", "--seeds", "0", "--scenes", "fig6_1_pinched", "--gtol", "1e-3",
                           "--out", "{tmp}/results.json"],
    "convergence/euler_ends.py": [],
    "fit/gradcheck.py": ["--help"],
}
# Scripts that write a tracked file (docs/convergence.png, the fascicle's CSV): run from a scratch
# copy of the repository's layout, with the files they read.
IN_A_COPY = {
    "convergence/plot.py": (["experiments/convergence/results.json"], "docs/convergence.png"),
    "data/make_jittered_fascicle.py": ([], "torchbundle/conf/data/jittered_fascicle.csv"),
}
# Imported by the scripts above (or by experiments' own tests), not run on their own.
MODULES = {"benchmarks/common.py", "benchmarks/naive.py", "benchmarks/batched_v0.py", "calibration/measures.py",
           "custom_term/confining_tube.py"}
SHELL = {"calibration/run_scenarios.sh"}  # the 15 full-size scenes, ~hours: its syntax only


def scripts() -> set[str]:
    return {p.relative_to(EXPERIMENTS).as_posix() for p in EXPERIMENTS.rglob("*") if p.suffix in (".py", ".sh")
            and not p.name.startswith("test_") and "results" not in p.parts}


def run(argv, cwd, timeout=600):
    done = subprocess.run(argv, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return done


@pytest.mark.slow
def test_every_script_has_a_run():
    """A new script gets a line above; a removed one leaves it."""
    known = set(RUNS) | set(IN_A_COPY) | MODULES | SHELL
    assert scripts() == known, (sorted(scripts() - known), sorted(known - scripts()))


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(RUNS))
def test_script_runs(script, tmp_path):
    args = [a.replace("{tmp}", str(tmp_path)) for a in RUNS[script]]
    done = run([sys.executable, str(EXPERIMENTS / script), *args], ROOT)
    if args == ["--help"]:
        assert done.stdout.startswith("usage:"), done.stdout[:500]
    if script == "benchmarks/scaling.py":  # it records a failed child process as a row, and exits 0
        rows = json.loads((EXPERIMENTS / "benchmarks" / "results" / "quick" / "scaling.json").read_text())["rows"]
        assert rows and not [r for r in rows if "error" in r], [r for r in rows if "error" in r][:1]
    if script == "convergence/run.py":
        (row,) = json.loads((tmp_path / "results.json").read_text())
        assert row["scene"] == "fig6_1_pinched" and row["n"] == 4 and row["converged"]


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(IN_A_COPY))
def test_script_that_writes_a_tracked_file_runs_in_a_copy(script, tmp_path):
    reads, writes = IN_A_COPY[script]
    for rel in [f"experiments/{script}", *reads]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, tmp_path / rel)
    (tmp_path / writes).parent.mkdir(parents=True, exist_ok=True)
    run([sys.executable, str(tmp_path / "experiments" / script)], tmp_path)
    out = tmp_path / writes
    assert out.is_file() and out.stat().st_size > 0
    if out.suffix == ".csv":  # the shipped data file is what its script makes
        assert out.read_text() == (ROOT / writes).read_text()


@pytest.mark.slow
def test_benchmark_scene_is_the_command_lines_calibrated_scene():
    """common.thesis_model's coefficients are the composed config's (material=thesis_per_node),
    not a fallback of its own: the drift of issue 23 item 2, caught where it happens."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_common", EXPERIMENTS / "benchmarks" / "common.py")
    common = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(common)
    mat = common.scene_config().material
    scene = common.scene_defaults()
    assert {k: scene[k] for k in ("b_int", "b_ext", "k", "c1", "c2", "c3")} == \
        {k: float(mat[k]) for k in ("b_int", "b_ext", "k", "c1", "c2", "c3")}
    assert (scene["l"], scene["m"], scene["n"], scene["length"]) == (5, 15, 40, 1.4)
    model = common.thesis_model(l=2, m=5, n=4)
    terms = {t.name: t for t in model.terms}
    assert float(terms["springs"].k) == float(mat.k) and float(terms["bending"].b_ext) == float(mat.b_ext)
    assert terms["non_overlap"].cut == "thesis" and model.scaling == "thesis"
    assert {"rotation", "clamped", "pinned"} <= set(model.energies(model.initial_state(0)))


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(SHELL))
def test_shell_script_parses(script):
    run(["bash", "-n", str(EXPERIMENTS / script)], ROOT)
