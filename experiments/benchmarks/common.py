"""Shared set-up of the benchmarks: one torch thread, the thesis-sized scene,
timing helpers, machine facts and JSON output. Run the scripts from the
repository root (``python experiments/benchmarks/run.py``)."""
from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import torch  # noqa: E402

import torchbundle as tb  # noqa: E402

torch.set_num_threads(1)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
# A smoke run (any script, or run.py, with --quick) writes to results/quick/
# (git-ignored), so it never overwrites the committed full-run numbers.
RESULTS = HERE / "results" / ("quick" if "--quick" in sys.argv[1:] else "")

# The thesis-sized scene (docs/model.md §7, second probe) as the command line composes it: the
# 2026 per-node calibration (material=thesis_per_node: per-node sums, the thesis's cut and penalty
# clamp) at the length it was calibrated with, the default clamped_clamped ends and loads, and the
# benchmarks' shape 5 x 15, n = 40 (the task's, not conf's resolution).
SCENE = ("material=thesis_per_node", "lattice=axisymmetric", "lattice.length=1.4", "lattice.l=5", "lattice.m=15",
         "lattice.n=40", "render=off")


def scene_config(*overrides):
    """The command line's config of :data:`SCENE`, with further ``key=value`` overrides."""
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        return compose(config_name="config", overrides=[*SCENE, *overrides])


def scene_defaults() -> dict:
    """The scene's shape, material and loads (per node), read from its composed config."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(scene_config(), resolve=True)
    lat, mat, loads = cfg["lattice"], cfg["material"], cfg["loads"]
    out = {k: lat[k] for k in ("l", "m", "n", "length", "radius")}
    out.update({k: mat[k] for k in ("b_int", "b_ext", "k", "c1", "c2", "c3")})
    out.update({k: loads[k] for k in ("nx", "np", "nrot")})
    return out


def thesis_model(nx=0.4, np_=None, nrot=0.01, n=None, l=None, m=None, dtype=torch.float64,
                 every_term=True) -> tb.Model:
    """The axisymmetric bundle with every term on: bending, springs, non-overlap,
    axial, radial pinch, rotation (left out with ``every_term=False``), clamped +
    pinned. Loads may be (S,) tensors; ``np_`` defaults to the config's.

    Built by the command line's ``cli.build_model`` from :func:`scene_config`, so
    the coefficients are its calibrated per-node ones (``scaling="thesis"``, the
    thesis's 4-of-8 cut, ``cut="thesis"``). The library's defaults (per-length,
    achiral, issue 13) would make this another scene: the achiral cut alone
    costs 1.4x an evaluation of it. As on the command line, a term whose
    coefficients are all zero is left out."""
    from torchbundle.app import cli

    shape = [f"lattice.{k}={v}" for k, v in (("l", l), ("m", m), ("n", n)) if v is not None]
    loads = dict(nx=nx, nrot=nrot if every_term else 0.0)
    if np_ is not None:
        loads["np"] = np_
    return cli.build_model(scene_config(*shape), dtype=dtype, **loads)


def best_time(fn, *, number=20, repeat=7, warmup=3) -> float:
    """Seconds per call: the minimum over ``repeat`` rounds of ``number`` calls
    (the minimum is the least disturbed by the other processes on the machine)."""
    for _ in range(warmup):
        fn()
    rounds = []
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        rounds.append((time.perf_counter() - t) / number)
    return min(rounds)


def interleaved(fns: dict, *, number=20, repeat=7, warmup=3) -> dict:
    """Like :func:`best_time` for several functions, rounds interleaved so that
    a burst of load from other processes hits all of them alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    rounds = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t = time.perf_counter()
            for _ in range(number):
                fn()
            rounds[k].append((time.perf_counter() - t) / number)
    return {k: min(v) for k, v in rounds.items()}


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(nproc=os.cpu_count(), cpu=cpu, torch=torch.__version__, python=platform.python_version(),
                threads=torch.get_num_threads(), loadavg=list(os.getloadavg()),
                time=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()))


def save(name: str, data: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    data = dict(data)
    data["machine"] = machine()
    path.write_text(json.dumps(data, indent=1, default=float))
    return path


def save_figure(fig, name: str) -> Path:
    """Lay out ``fig``, write it to results/<name> at 120 dpi and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / name
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def table(rows: list[dict], cols: list[str], fmt: dict | None = None) -> str:
    """A plain-text (markdown) table of ``rows``."""
    fmt = fmt or {}

    def cell(r, c):
        v = r.get(c, "")
        if isinstance(v, float):
            return format(v, fmt.get(c, ".4g"))
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "| " + " | ".join("---" for _ in cols) + " |"]
    lines += ["| " + " | ".join(cell(r, c) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def median(xs):
    return statistics.median(xs)
