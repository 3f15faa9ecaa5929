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

# The thesis-sized scene (docs/model.md §7, second probe), overridden by the
# calibrated defaults in torchbundle/conf/ where they are committed.
DEFAULTS = dict(l=5, m=15, n=40, length=24.0, radius=1.0, b_int=1.0, b_ext=10.0, k=0.01, c1=1e-3, c2=1.0,
                c3=1000.0, nx=0.4, np=0.1, nrot=0.0)


def scene_defaults() -> dict:
    """DEFAULTS with the material, Np, length and radius of torchbundle/conf/config.yaml and
    torchbundle/conf/lattice/axisymmetric.yaml, where present (the calibrated defaults)."""
    out = dict(DEFAULTS)
    try:
        import yaml

        cfg = yaml.safe_load((ROOT / "torchbundle" / "conf" / "config.yaml").read_text())
        for key in ("b_int", "b_ext", "k", "c1", "c2", "c3"):
            if key in cfg.get("material", {}):
                out[key] = float(cfg["material"][key])
        for key in ("np",):
            if key in cfg.get("loads", {}):
                out[key] = float(cfg["loads"][key])
        # The benchmarks' shape is the task's (5 x 15, n = 40), not conf's resolution.
        lat = yaml.safe_load((ROOT / "torchbundle" / "conf" / "lattice" / "axisymmetric.yaml").read_text())
        for key in ("length", "radius"):
            out[key] = float(lat.get(key, out[key]))
    except (OSError, ImportError, AttributeError, TypeError):
        pass
    return out


def thesis_model(nx=0.4, np_=None, nrot=0.01, n=None, l=None, m=None, dtype=torch.float64, skip_zero=False,
                 every_term=True) -> tb.Model:
    """The axisymmetric bundle with every term on: bending, springs, non-overlap,
    axial, radial pinch, rotation, clamped + pinned. Loads may be (S,) tensors.

    The coefficients are the command line's calibrated per-node ones, so the
    model is built as the command line builds it: ``scaling="thesis"`` and the
    thesis's 4-of-8 cut (``cut="thesis"``). The library's defaults (per-length,
    achiral, issue 13) would make this another scene: the achiral cut alone
    costs 1.4x an evaluation of it."""
    p = scene_defaults()
    lat = tb.AxisymmetricLattice(l or p["l"], m or p["m"], n or p["n"], p["length"], radius=p["radius"])
    terms = [tb.Bending(p["b_int"], p["b_ext"]), tb.Springs(p["k"]), tb.NonOverlap(p["c1"], p["c2"], cut="thesis"),
             tb.AxialLoad(nx), tb.RadialPinchLoad(p["np"] if np_ is None else np_)]
    if every_term:
        terms.append(tb.RotationLoad(nrot))
    return tb.Model(lat, terms, boundary=[tb.Clamped(p["c3"]), tb.Pinned(p["c3"])], dtype=dtype,
                    skip_zero=skip_zero, scaling="thesis")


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
