"""Faults in real processes: Ctrl-C (SIGINT) and kill -9 of the command line,
and seeded solves in two fresh interpreters. Each test starts Python
subprocesses (about 4 s of imports each on these machines), so they are the
slowest of the fast suite; none is marked slow, so the default test command
runs them (issue 16)."""
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import torchbundle as tb

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", HYDRA_FULL_ERROR="0",
           PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
TINY = ["lattice.l=1", "lattice.m=3", "lattice.n=4", "lattice.length=2", "loads.np=0.0", "loads.nx=0.01",
        "solver.gtol=1e-3", "solver.time_limit=null", "solver.max_iter=2000", "render=off"]
WAIT = 240  # s: the most any wait below may take on a loaded machine before the test fails


def make_cfg(*overrides):
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def _default_sigint():
    """In the child, before exec: SIGINT back to its default. A suite started
    in the background (``pytest ... &`` from a script) inherits SIGINT ignored,
    and so would every child: Python then installs no KeyboardInterrupt
    handler and these tests' Ctrl-C would do nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Child:
    """A subprocess whose merged stdout/stderr is collected by a thread."""

    def __init__(self, args):
        self.p = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, preexec_fn=_default_sigint)
        self.lines: list[str] = []
        self.thread = threading.Thread(target=lambda: self.lines.extend(self.p.stdout), daemon=True)
        self.thread.start()

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def wait_for(self, ready, what):
        deadline = time.time() + WAIT
        while not ready():
            if self.p.poll() is not None:
                pytest.fail(f"the child ended (rc {self.p.returncode}) before {what}:\n{self.output[-3000:]}")
            if time.time() > deadline:
                self.p.kill()
                pytest.fail(f"no {what} within {WAIT} s:\n{self.output[-3000:]}")
            time.sleep(0.02)

    def finish(self, timeout=WAIT):
        self.p.wait(timeout)
        self.thread.join(10)
        return self.p.returncode


def temporaries(folder: Path):
    return sorted(p.name for p in folder.rglob("*") if ".tmp" in p.name)


def test_sigint_during_a_real_command_line_solve(tmp_path):
    """Ctrl-C to ``python -m torchbundle`` while its solver iterates: it stops
    at once with a non-zero status and says KeyboardInterrupt; the folder
    holds no summary.json and no result.npz (it reads as incomplete, so a
    rerun redoes it) and no temporary file. The solve would run for 120 s."""
    run = tmp_path / "run"
    child = Child(["-m", "torchbundle", *TINY, "lattice.l=2", "lattice.m=6", "lattice.n=20",
                   "solver.gtol=1e-14", "solver.time_limit=120", "solver.max_iter=1000000",
                   "solver.log_every=1", f"hydra.run.dir={run}"])
    # the first progress line: the solver's loop is running (not still importing)
    child.wait_for(lambda: "iter " in child.output, "progress line")
    t = time.time()
    child.p.send_signal(signal.SIGINT)
    rc = child.finish()
    stopped_in = time.time() - t
    assert rc == 130, child.output[-3000:]
    assert "torchbundle: interrupted (KeyboardInterrupt)" in child.output, child.output[-3000:]
    assert "Traceback" not in child.output, child.output[-3000:]
    assert stopped_in < 60, stopped_in  # not the 120 s time limit
    assert not (run / "summary.json").exists() and not (run / "result.npz").exists()
    assert temporaries(run) == []
    assert "iter " in (run / "torchbundle.log").read_text()


def test_sigint_while_torch_optim_imports_dynamo(tmp_path):
    """Ctrl-C just after the "solving" line: torch.optim.LBFGS is importing
    torch._dynamo (2-8 s here), before the solver's loop and its interrupt
    handler. It ended in a KeyboardInterrupt traceback from inside the import
    (issue 16); now it is the command line's one line and status 130."""
    run = tmp_path / "run"
    child = Child(["-m", "torchbundle", *TINY, "solver.method=lbfgs", f"hydra.run.dir={run}"])
    child.wait_for(lambda: "solving " in child.output, "the solving line")
    child.p.send_signal(signal.SIGINT)
    rc = child.finish()
    assert rc == 130, child.output[-3000:]
    assert "torchbundle: interrupted (KeyboardInterrupt)" in child.output, child.output[-3000:]
    assert "Traceback" not in child.output and "Exception ignored" not in child.output, child.output[-3000:]
    assert not (run / "summary.json").exists() and temporaries(run) == []


KILLED_WRITER = textwrap.dedent("""
    # Rerun the scene (resume=false) into a folder that holds its complete
    # result, but stall half-way through writing result.npz: the test then
    # kills this process with SIGKILL, mid-write.
    import sys, time
    from pathlib import Path
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    from test_faults import make_cfg
    from torchbundle.app import cli

    outdir, ready = Path(sys.argv[2]), Path(sys.argv[3])

    def savez(f, **arrays):
        f.write(b"PK\\x03\\x04 half of a zip")
        f.flush()
        ready.touch()
        time.sleep(600)

    np.savez = savez
    cli.run(make_cfg(*sys.argv[4:], "resume=false"), outdir=outdir)
""")


def test_kill_9_mid_write_then_rerun_resumes(tmp_path):
    """kill -9 of a run while it rewrites result.npz: the old result.npz is
    intact under its name (the half-written file is a temporary beside it),
    summary.json is gone (removed before any output is rewritten), so the
    folder reads as incomplete; a rerun of the same config redoes it to the
    same bits, and the run after that finds it complete and skips it."""
    from torchbundle.app import cli

    out = tmp_path / "scene"
    cfg = make_cfg(*TINY)
    first = cli.run(cfg, outdir=out)
    before = (out / "result.npz").read_bytes()
    first_q = tb.load_result(out / "result.npz").q
    (tmp_path / "writer.py").write_text(KILLED_WRITER)
    ready = tmp_path / "ready"
    child = Child([str(tmp_path / "writer.py"), str(ROOT / "tests"), str(out), str(ready), *TINY])
    child.wait_for(ready.exists, "half-written result.npz")
    assert temporaries(out), "the child is not mid-write"
    os.kill(child.p.pid, signal.SIGKILL)
    assert child.finish() == -signal.SIGKILL
    assert (out / "result.npz").read_bytes() == before
    assert not (out / "summary.json").exists()
    redo = cli.run(cfg, outdir=out)
    assert not redo.get("skipped") and redo["converged"] and redo["energy"] == first["energy"]
    assert np.array_equal(tb.load_result(out / "result.npz").q, first_q)
    assert cli.run(cfg, outdir=out).get("skipped") is True


def seeded_solve() -> dict:
    """q and energy of one seeded scene solved by each method."""
    import torch

    torch.set_num_threads(1)
    lat = tb.AxisymmetricLattice(1, 4, 4, 2.0)
    model = tb.Model(lat, [tb.Bending(0.1, 1.0), tb.Springs(0.05), tb.NonOverlap(1e-3, 2.0), tb.AxialLoad(0.3),
                           tb.RadialPinchLoad(0.05)], boundary=[tb.Clamped(100.0), tb.Pinned(100.0)])
    out = {}
    for method in ("lbfgs", "scipy", "batched"):
        res = tb.minimize(model, model.initial_state(7), method=method, gtol=1e-6, max_iter=60)
        out[method] = res.q.numpy()
        out[method + "_energy"] = res.energy.numpy()
    return out


def test_seeded_solves_are_bitwise_identical_in_two_fresh_processes(tmp_path):
    """The same seeded solve in two new interpreters (started together) and
    in this one: q and the energy agree to the last bit, for every method."""
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import numpy as np; "
            "from test_faults import seeded_solve; np.savez(sys.argv[2], **seeded_solve())")
    children = [Child(["-c", code, str(ROOT / "tests"), str(tmp_path / f"p{i}.npz")]) for i in range(2)]
    here = seeded_solve()
    for child in children:
        assert child.finish() == 0, child.output[-3000:]
    a, b = np.load(tmp_path / "p0.npz"), np.load(tmp_path / "p1.npz")
    assert sorted(a.files) == sorted(here)
    for key in a.files:
        assert a[key].tobytes() == b[key].tobytes(), key
        assert a[key].tobytes() == here[key].tobytes(), key
