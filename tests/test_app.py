"""The application layer's start-up checks, output folders, faults and run
status (issues 12, 14, 16): every bad config value stops before any folder
is made, with one or two lines naming the key; sweeps never share a folder;
killed runs' temporary files are cleaned; read-only and full folders give one
line; an unconverged run says so and is re-run on resume."""
import errno
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchbundle.app import cli, collect, main as app_main

ROOT = Path(__file__).resolve().parent.parent
TINY = ["lattice.l=2", "lattice.m=4", "lattice.n=6", "lattice.length=4", "loads.nx=0.01", "loads.np=0.0",
        "solver.gtol=1e-4", "solver.max_iter=2000", "render=off"]
# Run from an empty folder, importing this checkout's torchbundle.
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", HYDRA_FULL_ERROR="0",
           PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))


def make_cfg(*overrides):
    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def precheck(monkeypatch, tmp_path, *args):
    """``app.main.precheck`` from an empty folder: (exit status, stderr lines)."""
    monkeypatch.chdir(tmp_path)
    try:
        status = app_main.precheck(list(args))
    except SystemExit as e:
        status = e.code
    return status


BAD = [
    ("lattice.l=-3", "lattice.l: l must be >= 1, got -3"),
    ("lattice.n=0", "lattice.n: n must be >= 2, got 0"),
    ("solver.method=bfgs", "solver.method: Invalid value 'bfgs', expected one of [auto, newton, lbfgs, scipy, batched, newton_krylov]"),
    ("render.field=curv", "render.field: Invalid value 'curv', expected one of [curvature, displacement, "
                          "radial_displacement, x]"),
    ("dtype=float16", "dtype: Invalid value 'float16', expected one of [float64, float32]"),
    ("solver.coordinates=knots", "solver.coordinates: Invalid value 'knots', expected one of [edges, joints]"),
    ("lattice=cartesian", "loads.np: radial_pinch acts on the axisymmetric or triangulated lattices only, "
                          "not lattice=cartesian"),
    ("loads.ny=0.1", "loads.ny/loads.nz: pinch acts on the cartesian lattices only"),
    ("material.k=-1", "material.k: k must be >= 0"),
    ("loads.nx=nan", "loads.nx: force (N_x) must be finite, got nan"),
    ("solver.gtol=-1", "solver.gtol: must be a finite number > 0, got -1"),
    ("solver.max_iter=0", "solver.max_iter: must be an integer >= 1, got 0"),
    ("solver.time_limit=-5", "solver.time_limit: must be a finite number > 0 or null, got -5"),
    ("solver.memory_limit=-1", "solver.memory_limit: must be a finite number >= 0 or null, got -1"),
    ("solver.coordinates=joints", "solver.coordinates: joints is supported by solver.method=scipy only"),
    ("solver.amplitude=-0.1", "solver.amplitude: must be a finite number >= 0, got -0.1"),
    ("solver.amplitude=nan", "solver.amplitude: must be a finite number >= 0, got nan"),
    ("solver.log_every=0", "solver.log_every: must be an integer >= 1, got 0"),
    ("solver.log_seconds=-1", "solver.log_seconds: must be a finite number > 0, got -1"),
    ("solver.log_seconds=0", "solver.log_seconds: must be a finite number > 0, got 0"),
    ("render.stiff_opacity=2", "render.stiff_opacity: must be in [0, 1], got 2"),
    ("threads=0", "threads: must be an integer >= 1, got 0"),
    ("resume=maybe", "resume: must be true"),
    ("name=../../x", "name: must be one folder name"),
    ("name=a/b", "name: must be one folder name"),
    ("bc=rotation", None),  # fine: checked to pass
    ("bc=clamped", "bc=clamped: no such bc"),  # a name from before the bc options named their ends
    ("bc.clamp=glue", "bc.clamp: Invalid value 'glue', expected one of [penalty, joint]"),
    ("lattice=round", "lattice=round: no such lattice"),
    ("experiment=nope", "experiment=nope: no such experiment"),
    # issue 23 item 14: each failed only after the solve, or said nothing
    ("render.cmap=notacmap", "render.cmap: must be a matplotlib colormap name (e.g. viridis, magma, coolwarm; "
                             "a name ending in _r reverses it), got 'notacmap'"),
    ("render.cmap=magma_r", None),
    ("material=nope", "material=nope: no such material\n  available: per_length, thesis_per_node"),
    ("seed=-1", "seed: must be an integer in [0, 2**64) (every run is seeded; -1 does not mean a random seed), "
                "got -1"),
]

#: Measured cross-sections (lattice=triangulated) the start-up checks refuse: the CSV's text, and the
#: one line that follows "torchbundle: error: lattice.points_file: <path>".
BAD_POINTS = {
    "collinear": ("y,z\n0,0\n1,1\n2,2\n3,3\n", ": points cannot be triangulated (collinear or degenerate): all 4 "
                  "filaments lie on one line, and a triangulated lattice needs a two-dimensional cross-section"),
    "near_duplicate": ("y,z\n0,0\n1,0\n0,1\n1,1\n0.5,0.5\n0.5,0.500000001\n",
                       ": points: filaments 4 and 5 (counting from 0), at (y, z) = (0.5, 0.5) and (0.5, 0.5), are "
                       "1e-09 apart, less than 0.001 of the median neighbour spacing 0.707; merge or move them"),
    "header": ("z,y\n0,0\n1,0\n0,1\n", " line 1: the header 'z,y' is not 'y,z' or 'y,z,stiff' (the columns are "
               "read in that order)"),
    "header_x": ("# measured\nx,y,stiff\n0,0,1\n1,0,1\n0,1,1\n", " line 2: the header 'x,y,stiff' is not 'y,z' or "
                 "'y,z,stiff' (the columns are read in that order)"),
}


@pytest.mark.parametrize("overrides, message", [
    (["dtype=float32", "loads.nx=1e39"], "loads.nx: term AxialLoad (name 'axial'): coefficient force (N_x) = 1e+39 "
                                         "overflows the model's dtype torch.float32"),
    (["dtype=float32", "material.k=1e40"], "material.k: term Springs"),
    (["dtype=float32", "bc=pinned_pinned", "bc.twist=-1e39"], "bc.twist: term Pinned"),
])
def test_a_coefficient_that_overflows_float32_names_its_key(overrides, message, monkeypatch, tmp_path, capsys):
    """It was a ValueError naming only the term and its Python argument
    (issue 16 item 8): the config key comes first now, as for every bad value."""
    assert precheck(monkeypatch, tmp_path, *overrides) == 2
    err = capsys.readouterr().err
    assert err.startswith("torchbundle: error: " + message), err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("override, message", BAD, ids=[b[0] for b in BAD])
def test_bad_value_stops_before_any_folder(override, message, monkeypatch, tmp_path, capsys):
    status = precheck(monkeypatch, tmp_path, override)
    err = capsys.readouterr().err
    if message is None:
        assert status is None and err == ""
        return
    assert status == 2, err
    lines = err.strip().splitlines()
    assert 1 <= len(lines) <= 2 and lines[0].startswith("torchbundle: error: "), err
    assert message in err, err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # no outputs/, no .hydra, no log


@pytest.mark.parametrize("case", BAD_POINTS)
def test_bad_cross_section_stops_before_any_folder(case, monkeypatch, tmp_path, capsys):
    text, message = BAD_POINTS[case]
    csv = tmp_path / "points.csv"
    csv.write_text(text)
    run = tmp_path / "run"
    run.mkdir()
    status = precheck(monkeypatch, run, "lattice=triangulated", f"lattice.points_file={csv}", "lattice.n=4")
    err = capsys.readouterr().err
    assert status == 2, err
    assert err == f"torchbundle: error: lattice.points_file: {csv}{message}\n", err
    assert list(run.iterdir()) == []


def test_wrong_experiment_lists_the_nested_experiments(monkeypatch, tmp_path, capsys):
    assert precheck(monkeypatch, tmp_path, "experiment=thesis/fig8_3") == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and lines[1].strip().startswith("available: ")
    for name in ("thesis/fig8_3_torsional", "analysis/euler_validation", "twist/asm_twist_sweep",
                 "cross_section/jittered_fascicle", "custom_term"):
        assert name in lines[1]


def test_every_scene_of_a_sweep_is_checked_first(monkeypatch, tmp_path, capsys):
    assert precheck(monkeypatch, tmp_path, "-m", "lattice.n=6,1", "render=off") == 2
    assert "lattice.n: n must be >= 2, got 1" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_subprocess_bad_value_exit_2_no_traceback_no_folder(tmp_path):
    for args in (["lattice.l=-3"], ["-m", "loads.nx=0.1,0.2", f"outdir={tmp_path / 'x'}"]):
        p = subprocess.run([sys.executable, "-m", "torchbundle", *args], cwd=tmp_path, env=ENV,
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 2, p.stderr
        assert len(p.stderr.strip().splitlines()) <= 2 and "Traceback" not in p.stderr, p.stderr
        assert p.stderr.startswith("torchbundle: error: ")
        assert list(tmp_path.iterdir()) == []


# -- issue 16: folders --------------------------------------------------------
def test_multirun_refuses_outdir(monkeypatch, tmp_path, capsys):
    """-m ... outdir=X would write every scene into X (each overwriting the last)."""
    assert precheck(monkeypatch, tmp_path, "-m", "loads.nx=0.1,0.2", "outdir=somewhere") == 2
    err = capsys.readouterr().err
    assert "outdir: a multirun puts each scene in its own folder" in err
    # run() refuses it too, inside a multirun job (where the pre-check was bypassed).
    from hydra.core.hydra_config import HydraConfig

    class _H:
        mode = "RunMode.MULTIRUN"

    monkeypatch.setattr(HydraConfig, "initialized", staticmethod(lambda: True))
    monkeypatch.setattr(HydraConfig, "get", staticmethod(lambda: _H()))
    with pytest.raises(ValueError, match="outdir: a multirun puts each scene"):
        cli.output_dir(make_cfg(*TINY, f"outdir={tmp_path / 'x'}"))


# -- issue 23 item 19: one live run per folder ----------------------------------
#: A process that holds a folder's lock until its stdin closes; it prints "held" once it holds it.
HOLDER = """
import sys
from torchbundle.app.lock import acquire
acquire(sys.argv[1])
print("held", flush=True)
sys.stdin.read()
"""


@pytest.fixture
def held_folder(tmp_path):
    """A folder that another live process holds: (folder, that process)."""
    folder = tmp_path / "shared"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], env=ENV, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "held\n"
    yield folder, holder
    holder.stdin.close()
    holder.wait(timeout=60)


def in_use(folder, pid) -> str:
    return (f"{folder.resolve()}: another run (pid {pid}) is writing in this folder; wait for it to end, or "
            f"give this run its own folder (hydra.run.dir=... or outdir=...)")


def test_a_run_refuses_a_folder_another_live_run_holds(held_folder):
    from torchbundle.app.lock import FolderInUse

    folder, holder = held_folder
    with pytest.raises(FolderInUse) as info:
        cli.run(make_cfg(*TINY), outdir=folder)
    assert str(info.value) == in_use(folder, holder.pid)
    assert sorted(p.name for p in folder.iterdir()) == [".torchbundle.lock"]  # nothing written
    holder.stdin.close()
    holder.wait(timeout=60)  # the holder ends: its lock goes with it, the file stays and blocks nothing
    summary = cli.run(make_cfg(*TINY), outdir=folder)
    assert summary["status"] == "converged" and (folder / "summary.json").is_file()


def test_the_command_line_refuses_a_held_folder_before_hydra_writes(held_folder):
    folder, holder = held_folder
    p = subprocess.run([sys.executable, "-m", "torchbundle", *TINY, f"hydra.run.dir={folder}"], cwd=folder.parent,
                       env=ENV, capture_output=True, text=True, timeout=300)
    assert p.returncode == 1, p.stderr
    assert p.stderr == f"torchbundle: error: {in_use(folder, holder.pid)}\n"
    assert sorted(q.name for q in folder.iterdir()) == [".torchbundle.lock"]  # no .hydra/, no log


def test_a_folder_held_by_this_process_is_held_until_its_first_holder_lets_go(tmp_path):
    from torchbundle.app import lock

    with lock.holding(tmp_path / "a"):
        with lock.holding(tmp_path / "a"):  # the command line's pre-check, then run: one lock
            pass
        assert (tmp_path / "a").resolve() in lock._HELD
    assert (tmp_path / "a").resolve() not in lock._HELD


def test_default_run_folders_of_one_second_differ_by_pid(monkeypatch, tmp_path):
    """Two runs started in the same second shared outputs/<name>/<date>_<time>/."""
    monkeypatch.chdir(tmp_path)
    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", return_hydra_config=True)
    from hydra.core.utils import setup_globals

    setup_globals()  # the now: resolver
    folder = Path(str(cfg.hydra.run.dir))
    assert folder.parts[:2] == ("outputs", "default") and folder.name.endswith(f"_{os.getpid()}"), folder


def test_name_stays_inside_the_output_root(tmp_path):
    for bad in ("../../../x", "..", "a/b", "/abs", "x\x00y", ""):
        with pytest.raises(ValueError, match="name: must be one folder name"):
            cli.run(make_cfg(*TINY, f"name='{bad}'") if bad else make_cfg(*TINY, "name=''"), outdir=tmp_path / "o")
    assert not (tmp_path / "o").exists()
    # The sweep's sub-folder names from overrides never climb out either.
    from torchbundle.app.config import scene_dirname

    assert "/" not in scene_dirname("name=../../x,loads.nx=0.1")


def test_temporary_files_of_a_killed_run_are_removed(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    stale = [out / ".result.ab12_x.tmp.npz", out / ".summary.k9q.tmp.json", out / ".side.zz.tmp.png"]
    for p in stale:
        p.write_bytes(b"half")
    (out / ".bundle.q1w2.tmpdir").mkdir()
    (out / ".bundle.q1w2.tmpdir" / "bundle.vtm").write_text("x")
    keep = out / ".hydra"
    keep.mkdir()
    s = cli.run(make_cfg(*TINY), outdir=out)
    assert s["status"] == "converged"
    assert not any(p.exists() for p in stale) and not (out / ".bundle.q1w2.tmpdir").exists()
    assert keep.is_dir() and (out / "summary.json").is_file()
    assert not [p.name for p in out.iterdir() if ".tmp" in p.name]


def test_analysis_writes_go_through_the_atomic_write(tmp_path, monkeypatch):
    """Figures (savefig), the GIF and the jobs' JSON are written to a temporary
    name and renamed: a failure mid-write leaves no file at the final path."""
    import numpy as np

    from torchbundle.analysis import plots
    from torchbundle.app import jobs

    path = plots.convergence(tmp_path / "c.png", [8, 16, 32], {"a": [1e-2, 2.5e-3, 6e-4]})
    assert path.stat().st_size > 1000
    calls = []
    real = plots.atomic_path

    def spy(p):
        calls.append(Path(p).name)
        return real(p)

    monkeypatch.setattr(plots, "atomic_path", spy)
    plots.convergence(tmp_path / "d.png", [8, 16], {"a": [1e-2, 2.5e-3]})
    assert calls == ["d.png"]

    def boom(self, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    from matplotlib.figure import Figure

    monkeypatch.setattr(Figure, "savefig", boom)
    with pytest.raises(OSError):
        plots.convergence(tmp_path / "e.png", [8, 16], {"a": [1e-2, 2.5e-3]})
    assert not (tmp_path / "e.png").exists() and not list(tmp_path.glob(".e.*"))
    jobs._write(tmp_path, "r.json", {"x": np.float64(1.5)})
    assert json.loads((tmp_path / "r.json").read_text()) == {"x": 1.5}
    monkeypatch.setattr(json, "dumps", lambda *a, **k: (_ for _ in ()).throw(OSError(errno.ENOSPC, "full")))
    with pytest.raises(OSError):
        jobs._write(tmp_path, "r.json", {"x": 2.0})
    assert json.loads((tmp_path / "r.json").read_text()) == {"x": 1.5}  # the old file, whole


# Calls that write a file, and the two that are atomic in their own way.
WRITERS = {"savefig", "mimsave", "imwrite", "write_text", "write_bytes", "save", "savez", "savez_compressed",
           "dump", "to_csv", "screenshot"}
OWN_WAY = {
    ("render.py", "save"),  # the .vtm and its pieces: a temporary folder, renamed into place at the end
    ("render.py", "screenshot"),  # return_img=True: an array, no file
    ("memory.py", "open"),  # "5" to /proc/self/clear_refs: resets the kernel's peak-memory count, no file
}


def _unguarded_writes(root: Path) -> list[str]:
    import ast

    def atomic(node):
        return any(isinstance(i.context_expr, ast.Call) and getattr(i.context_expr.func, "attr",
                   getattr(i.context_expr.func, "id", "")) in ("atomic_path", "atomic_write") for i in node.items)

    hits = []
    for path in sorted(root.rglob("*.py")):
        if path == root / "io.py":  # the atomic write itself
            continue

        def visit(node, inside):
            inside = inside or (isinstance(node, ast.With) and atomic(node))
            if isinstance(node, ast.Call):
                name = getattr(node.func, "attr", getattr(node.func, "id", ""))
                mode = next((a.value for a in node.args[1:2] if isinstance(a, ast.Constant)), None)
                mode = next((k.value.value for k in node.keywords if k.arg == "mode"
                             and isinstance(k.value, ast.Constant)), mode)
                writes = name in WRITERS or (name == "open" and isinstance(mode, str) and set(mode) & set("wax"))
                if writes and not inside and (path.name, name) not in OWN_WAY:
                    hits.append(f"{path.relative_to(root)}:{node.lineno}: {name}")
            for child in ast.iter_child_nodes(node):
                visit(child, inside)
        visit(ast.parse(path.read_text()), False)
    return hits


def test_every_file_is_written_through_the_atomic_write():
    """The README says every file is written to a temporary name and renamed
    (issue 16 item 3). Found by this scan: the material-recovery job wrote its
    JSON with write_text and its figure with a bare savefig."""
    assert _unguarded_writes(ROOT / "torchbundle") == []


def test_read_only_resume_of_a_complete_run_skips(tmp_path, monkeypatch, capsys):
    if os.geteuid() == 0:
        # root writes anywhere: make os.access report the folder read-only instead.
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, m: False if (m & os.W_OK and Path(p) == run_dir) else real(p, m))
    run_dir = tmp_path / "run"
    cli.run(make_cfg(*TINY), outdir=run_dir)
    os.chmod(run_dir, 0o555)
    try:
        status = precheck(monkeypatch, tmp_path, *TINY, f"hydra.run.dir={run_dir}")
        out = capsys.readouterr()
        assert status == 0 and "skipping" in out.out and "read-only" in out.out, out
        # A read-only folder without that run: one line, exit 1.
        status = precheck(monkeypatch, tmp_path, *TINY, "loads.nx=0.02", f"hydra.run.dir={run_dir}")
        err = capsys.readouterr().err
        assert status == 1 and "not writable" in err and str(run_dir) in err and len(err.strip().splitlines()) == 1
    finally:
        os.chmod(run_dir, 0o755)


def test_log_file_that_cannot_be_opened_warns_once(tmp_path, capsys):
    h = app_main.SafeFileHandler(str(tmp_path / "no" / "such" / "dir" / "torchbundle.log"))
    h.emit(logging.LogRecord("torchbundle", logging.INFO, __file__, 1, "hello", None, None))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning: no log file: cannot write" in err


def test_collect_on_a_read_only_folder_or_full_disk(tmp_path, monkeypatch, capsys):
    d = tmp_path / "sweep" / "job0"
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({"energy": 1.0, "status": "not_converged", "stable": None}))

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(collect, "atomic_write", full)
    assert collect.main([str(tmp_path / "sweep")]) == 1
    err = capsys.readouterr().err
    assert err.strip() == f"torchbundle-collect: cannot write {tmp_path / 'sweep' / 'summary.csv'}: " \
                          f"{os.strerror(errno.ENOSPC)}"

    def ro(*a, **k):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(tmp_path / "sweep" / ".x.tmp.csv"))

    monkeypatch.setattr(collect, "atomic_write", ro)
    assert collect.main([str(tmp_path / "sweep")]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Permission denied" in err and "summary.csv" in err
    monkeypatch.undo()
    out, rows = collect.collect(tmp_path / "sweep")
    assert rows[0]["status"] == "not_converged" and rows[0]["stable"] is None


def test_full_disk_during_a_run_is_one_line(tmp_path, monkeypatch, capsys):
    from torchbundle import io as tbio

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "run" / "result.npz"))

    monkeypatch.setattr(cli, "save_solve", full)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["torchbundle", *TINY, f"hydra.run.dir={tmp_path / 'run'}"])
    with pytest.raises(SystemExit) as e:
        app_main.main()
    assert e.value.code == 1
    err = capsys.readouterr().err
    assert f"torchbundle: error: cannot write {tmp_path / 'run' / 'result.npz'}: No space left" in err
    assert len(err.strip().splitlines()) == 1
    assert tbio  # the library's writer was the one replaced


# -- issue 21: a run past its memory limit, and the peak it reports ----------
def test_a_run_past_its_memory_limit_says_so_in_status_log_and_summary(tmp_path, caplog):
    cfg = make_cfg(*TINY, "solver.memory_limit=0.001")  # GiB: far below what the process holds
    with caplog.at_level(logging.INFO, logger="torchbundle"):
        s = cli.run(cfg, outdir=tmp_path)
    assert s["status"] == "not_converged" and "memory_limit" in s["message"]
    last = caplog.records[-1]
    assert last.levelno == logging.WARNING and "did not converge" in last.getMessage()
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["status"] == "not_converged" and "memory_limit" in on_disk["message"]
    assert on_disk["peak_memory_gb"] > 0.01


def test_summary_reports_the_solves_peak_memory(tmp_path):
    s = cli.run(make_cfg(*TINY), outdir=tmp_path)
    assert s["status"] == "converged" and 0.01 < s["peak_memory_gb"] < 64


# -- issue 12: status, warning, resume ----------------------------------------
def test_unconverged_run_warns_records_status_and_is_rerun(tmp_path, caplog):
    cfg = make_cfg(*TINY, "solver.max_iter=3")
    with caplog.at_level(logging.INFO, logger="torchbundle"):
        s = cli.run(cfg, outdir=tmp_path)
    assert s["status"] == "not_converged" and s["converged"] is False
    assert "stable" in s and "min_eigenvalue" in s
    last = caplog.records[-1]
    assert last.levelno == logging.WARNING and "did not converge" in last.getMessage()
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["status"] == "not_converged"
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="torchbundle"):
        again = cli.run(cfg, outdir=tmp_path)  # resume=true: not converged, so re-run
    assert "skipped" not in again
    assert any("status is not_converged: re-running" in r.getMessage() for r in caplog.records)
    skip = cli.run(make_cfg(*TINY, "solver.max_iter=3", "resume=all"), outdir=tmp_path)
    assert skip["skipped"] is True
    # The method asked is logged, and summary.json says what it ran.
    assert any("method auto" in r.getMessage() for r in caplog.records)
    assert on_disk["stages"][0] in ("newton", "newton_krylov")


def test_converged_run_is_skipped_on_resume(tmp_path):
    cfg = make_cfg(*TINY)
    s = cli.run(cfg, outdir=tmp_path)
    assert s["status"] == "converged"
    assert cli.run(cfg, outdir=tmp_path)["skipped"] is True


def test_status_comes_from_the_result_where_it_has_one():
    class R:
        converged = True
        status = "saddle"
        stable = False
        min_eigenvalue = -0.25

    assert cli.result_status(R()) == ("saddle", False, -0.25)

    class Old:
        converged = False

    assert cli.result_status(Old()) == ("not_converged", None, None)
    assert cli._status_warning("saddle", False, -0.25, R()).startswith("the solve ended at a saddle")


def test_missing_optional_package_names_the_extra(monkeypatch):
    import builtins

    from torchbundle import _optional, render

    cfg = make_cfg(*TINY, "render=on")
    real = builtins.__import__

    def no_pyvista(name, *a, **k):
        if name.split(".")[0] in ("pyvista", "matplotlib"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pyvista)
    import importlib

    monkeypatch.setattr(importlib, "import_module", lambda n, *a: no_pyvista(n))
    with pytest.raises(_optional.MissingOptionalDependency) as e:
        render.bundle_multiblock(None, None)
    assert str(e.value) == "pyvista is not installed (renders): pip install 'torchbundle[render]'"
    with pytest.raises(ImportError, match=r"matplotlib is not installed \(figures\): pip install 'torchbundle\[render\]'"):
        _optional.figure()
    monkeypatch.setattr(cli, "_has_render", lambda: False)
    with pytest.raises(ValueError, match=r"render: renders need PyVista: pip install 'torchbundle\[render\]'"):
        cli.validate(cfg)


def test_no_backend_switch_in_the_library():
    import re

    for p in (ROOT / "torchbundle").rglob("*.py"):
        if "app" in p.relative_to(ROOT / "torchbundle").parts:
            continue
        text = p.read_text()
        assert not re.search(r"matplotlib\.use\(|import matplotlib\.pyplot|from matplotlib import pyplot", text), p


def test_a_user_config_folder_on_the_search_path(tmp_path, monkeypatch, capsys):
    """hydra.searchpath adds a user's folder: its experiment is found beside
    the packaged ones, and the start-up check passes it."""
    (tmp_path / "myconf" / "experiment").mkdir(parents=True)
    (tmp_path / "myconf" / "experiment" / "mine.yaml").write_text(
        "# @package _global_\nname: mine\nloads:\n  nx: 0.123\n")
    sp = f"hydra.searchpath=[file://{tmp_path / 'myconf'}]"
    cfg = make_cfg(sp, "experiment=mine")
    assert cfg.name == "mine" and cfg.loads.nx == 0.123
    work = tmp_path / "work"
    work.mkdir()
    assert precheck(monkeypatch, work, sp, "experiment=mine", "render=off") is None
    assert precheck(monkeypatch, work, sp, "experiment=mine", "lattice.n=1") == 2
    assert "lattice.n: n must be >= 2" in capsys.readouterr().err


def test_a_large_sweep_checks_each_value_of_each_key(monkeypatch):
    monkeypatch.setattr(app_main, "MAX_PRECHECK", 4)
    combos = app_main._expand(["loads.nx=0.1,0.2,0.3", "lattice.n=6,1", "render=off"], multirun=True)
    assert combos[0] == ["loads.nx=0.1", "lattice.n=6", "render=off"]
    assert ["loads.nx=0.1", "lattice.n=1", "render=off"] in combos and len(combos) == 4
    assert len(app_main._expand(["loads.nx=0.1,0.2", "lattice.n=6,7"], multirun=True)) == 4  # the product


# -- issue 16: Ctrl-C at any point after start-up ---------------------------------
def _interrupt_lbfgs(monkeypatch):
    """Ctrl-C while ``torch.optim.LBFGS(...)`` first imports torch._dynamo
    (several seconds on a loaded machine, before the solver's own handler)."""
    import torch

    def lbfgs(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(torch.optim, "LBFGS", lbfgs)


def _interrupt_solve(monkeypatch):
    """Ctrl-C while the solver iterates: the best state so far rides on the exception."""
    real = cli.minimize

    def minimize(*a, callback=None, **k):
        def stop(info):
            if info.iteration >= 2:
                raise KeyboardInterrupt
        return real(*a, callback=stop, **k)
    monkeypatch.setattr(cli, "minimize", minimize)


def _interrupt_write(monkeypatch):
    def save(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "save_solve", save)


def _interrupt_precheck(monkeypatch):
    def check(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(app_main, "_check_all", check)


@pytest.mark.parametrize("where", [_interrupt_precheck, _interrupt_lbfgs, _interrupt_solve, _interrupt_write],
                         ids=["precheck", "dynamo_import", "solve", "write"])
def test_ctrl_c_anywhere_after_start_up_is_one_line_and_status_130(tmp_path, monkeypatch, capsys, where):
    """A Ctrl-C in torch.optim's first import of torch._dynamo came before the
    solver's interrupt handler and ended in a traceback (issue 16); at every
    point after start-up the command line now ends in one line and status
    130, and a second Ctrl-C while it exits is ignored."""
    import signal

    handlers = []
    monkeypatch.setattr(signal, "signal", lambda sig, h: handlers.append((sig, h)))  # not this pytest process's
    where(monkeypatch)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["torchbundle", *TINY, "solver.method=lbfgs", "solver.log_every=1",
                                      f"hydra.run.dir={tmp_path / 'run'}"])
    with pytest.raises(SystemExit) as e:
        app_main.main()
    assert e.value.code == 130
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if "iter " not in line]
    assert len(lines) == 1 and lines[0].startswith("torchbundle: interrupted (KeyboardInterrupt)"), err
    assert "Traceback" not in err
    assert (signal.SIGINT, signal.SIG_IGN) in handlers
    if where is _interrupt_solve:
        assert "best energy so far" in lines[0]
    assert not (tmp_path / "run" / "summary.json").exists()
