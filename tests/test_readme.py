"""Every shell and Python block of README.md runs, so no example breaks silently.

The blocks are the ```bash / ```sh and ```python fences of README.md. Each
shell line is one of the commands below; any other command fails
``test_every_shell_command_has_a_rule`` (add a rule here when the README
gains one). What runs, and what is substituted:

* ``pip install ...``: not run (it needs the network). Checked instead:
  every extra it names exists in pyproject.toml, ``test`` brings ``render``,
  and a pinned ``torch==X`` is the installed torch.
* ``python -m pytest ...``: its ``-m`` marker expression names registered
  markers (fast); the slow test runs it with ``--collect-only`` (the suite
  cannot run inside itself).
* ``python -m torchbundle ARGS``: the fast test composes ARGS into a config
  (the first value of a ``-m`` sweep; ``--cfg`` flags dropped) and builds
  its model, which catches a wrong key, group or an incompatible scene
  without solving. The slow test runs the command in an empty folder with
  :data:`SMALL` appended (a small bundle, a loose gtol; the render stays
  on), and checks that the files the README lists are written.
* Python blocks: the fast tests run them in this process, and in a fresh
  interpreter, as written (they are sized to run in seconds). A block that
  prints says what it prints in the paragraph after it, as backquoted
  ``name: value`` lines; each must be a line of its output, numbers to the
  digits shown (two units of the last digit, for another platform's
  rounding).
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", HYDRA_FULL_ERROR="0",
           PYTHONPATH=str(ROOT))
#: Appended to every ``python -m torchbundle`` command of the slow test.
SMALL = ["lattice.l=2", "lattice.m=6", "lattice.n=6", "solver.gtol=1e-4", "render.size=[900,400]"]


def blocks(kind: str) -> list[str]:
    """The README's fenced blocks of ``kind`` ("shell" or "python"), in order."""
    langs = ("bash", "sh") if kind == "shell" else ("python",)
    return [m.group(2) for m in re.finditer(r"^```(\w+)\n(.*?)^```", README.read_text(), re.S | re.M)
            if m.group(1) in langs]


NUMBER = re.compile(r"[-+]?\d+\.\d+(?:e[-+]?\d+)?")


def claimed_output(index: int) -> list[str]:
    """The ``name: value`` spans of the paragraph after python block ``index``:
    the lines the README says the block prints."""
    fences = list(re.finditer(r"^```python\n.*?^```\n", README.read_text(), re.S | re.M))
    after = README.read_text()[fences[index].end():].lstrip("\n").split("\n\n")[0]
    return re.findall(r"`([^`]*: [^`]*)`", after)


def same_output(printed: str, claimed: str) -> bool:
    """``printed`` is the ``claimed`` line: equal words and integers, and each
    decimal within two units of the claimed number's last digit."""
    if NUMBER.sub("#", printed.strip()) != NUMBER.sub("#", claimed.strip()):
        return False
    for p, c in zip(NUMBER.findall(printed), NUMBER.findall(claimed)):
        mantissa, _, exponent = c.lower().partition("e")
        unit = 10.0 ** (int(exponent or 0) - len(mantissa.split(".")[1]))
        if abs(float(p) - float(c)) > 2 * unit:
            return False
    return True


def shell_commands() -> list[list[str]]:
    """Every shell command as argv, continuation lines joined and comments dropped."""
    out = []
    for block in blocks("shell"):
        for line in block.replace("\\\n", " ").splitlines():
            argv = shlex.split(line, comments=True)
            if argv:
                out.append(argv)
    return out


def kind_of(argv: list[str]) -> str | None:
    if argv[:2] == ["pip", "install"]:
        return "pip"
    if argv[:3] == ["python", "-m", "pytest"]:
        return "pytest"
    if argv[:3] == ["python", "-m", "torchbundle"]:
        return "cli"
    return None


def cli_overrides(argv: list[str]) -> list[str]:
    """The Hydra overrides of a ``python -m torchbundle`` command, for one scene."""
    args, out = argv[3:], []
    for a in args:
        if a in ("-m", "--multirun") or a.startswith("--cfg") or a in ("job", "hydra", "all"):
            continue
        key, _, value = a.partition("=")
        out.append(f"{key}={value.split(',')[0]}" if "," in value and "[" not in value else a)
    return out


def test_the_readme_has_the_blocks_a_newcomer_needs():
    kinds = [kind_of(a) for a in shell_commands()]
    assert kinds.count("pip") == 1 and kinds.count("pytest") == 1 and kinds.count("cli") >= 3
    assert len(blocks("python")) >= 1
    assert len(README.read_text().splitlines()) < 220


def test_every_shell_command_has_a_rule():
    unknown = [" ".join(a) for a in shell_commands() if kind_of(a) is None]
    assert not unknown, f"README commands with no rule in tests/test_readme.py: {unknown}"


def test_pip_install_names_real_extras_and_the_installed_torch():
    import torch

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = meta["optional-dependencies"]
    (argv,) = [a for a in shell_commands() if kind_of(a) == "pip"]
    for spec in argv[2:]:
        if spec.startswith(".["):
            names = spec[2:spec.index("]")].split(",")
            assert names and all(n in extras for n in names), (spec, sorted(extras))
            assert any("[render" in d or ",render" in d for n in names for d in extras[n]), \
                "the README's install must bring the render extra"
        elif spec.startswith("torch=="):
            assert torch.__version__.split("+")[0] == spec.split("==")[1]


def test_pytest_command_uses_registered_markers():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    registered = {m.split(":")[0].strip() for m in meta["markers"]}
    (argv,) = [a for a in shell_commands() if kind_of(a) == "pytest"]
    args = argv[3:]  # after "python -m pytest"
    if "-m" in args:
        words = set(re.findall(r"\w+", args[args.index("-m") + 1])) - {"not", "and", "or"}
        assert words <= registered, (words, registered)


@pytest.mark.parametrize("argv", [a for a in shell_commands() if kind_of(a) == "cli"], ids=" ".join)
def test_cli_commands_compose_and_build(argv):
    from test_cli import make_cfg

    from torchbundle.app.cli import build_model

    cfg = make_cfg(*cli_overrides(argv))
    model = build_model(cfg)
    assert model.lattice.num_filaments > 0


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_python_blocks_run_in_process(index):
    """Each block runs to its end in this interpreter (under a second: the imports are done);
    compiling alone let a renamed function or a changed signature through."""
    import torch

    threads = torch.get_num_threads()
    try:
        exec(compile(blocks("python")[index], f"README.md python block {index}", "exec"), {"__name__": "__readme__"})
    finally:
        torch.set_num_threads(threads)  # the block sets one thread for itself


# -- the blocks run -------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("argv", [a for a in shell_commands() if kind_of(a) == "cli"], ids=" ".join)
def test_cli_commands_run(argv, tmp_path):
    cmd = [sys.executable, *argv[1:]] + ([] if any(a.startswith("--cfg") for a in argv) else SMALL)
    done = subprocess.run(cmd, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    if any(a.startswith("--cfg") for a in argv):
        assert "lattice:" in done.stdout
        return
    summaries = list(tmp_path.rglob("summary.json"))
    assert summaries, done.stderr[-2000:]
    for s in summaries:
        names = {p.name for p in s.parent.iterdir()}
        assert {"result.npz", "bundle.vtm", "torchbundle.log", ".hydra"} <= names, names
        assert "bundle.png" in names or "render=off" in argv, names
    if argv == ["python", "-m", "torchbundle"]:  # the first run: where the README says its files are
        assert [p.relative_to(tmp_path).parts[:2] for p in summaries] == [("outputs", "default")]


@pytest.mark.slow
def test_pytest_command_collects():
    (argv,) = [a for a in shell_commands() if kind_of(a) == "pytest"]
    done = subprocess.run([sys.executable, *argv[1:], "--collect-only", "-p", "no:cacheprovider"], cwd=ROOT,
                          env=ENV, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0 and "collected" in done.stdout, done.stdout[-2000:]


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_python_blocks_print_what_the_readme_says(index, tmp_path):
    script = tmp_path / "block.py"
    script.write_text(blocks("python")[index])
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=ENV, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    claims, printed = claimed_output(index), done.stdout.splitlines()
    assert claims or not printed, f"block {index} prints, but the README does not say what:\n{done.stdout}"
    wrong = [c for c in claims if not any(same_output(p, c) for p in printed)]
    assert not wrong, f"the README claims {wrong}; the block printed:\n{done.stdout}"


@pytest.mark.parametrize("printed, claimed, same", [
    ("tube energy: 0.001378", "tube energy: 0.001377", True),
    ("tube energy: 0.000000", "tube energy: 0.001377", False),  # the stale claim of issue 23 item 13
    ("converged: True iterations: 3", "converged: True iterations: 5", False),
    ("largest radius: 1.0155", "largest radius: 1.0033", False),
    ("largest radius: 1.0034", "largest radius: 1.0033", True),
])
def test_same_output_reads_numbers_to_the_digits_shown(printed, claimed, same):
    assert same_output(printed, claimed) is same
