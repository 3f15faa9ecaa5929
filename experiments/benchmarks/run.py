"""Run every benchmark, print its tables, write results/*.json and the plots.

    python experiments/benchmarks/run.py            # the full set (about 30 min on 2 cores)
    python experiments/benchmarks/run.py --quick    # a smoke run (a few minutes)
    python experiments/benchmarks/run.py --only eval peer

One torch thread per process; the sweep uses two worker processes. The
PyElastica peer needs ``pip install -e ".[bench]"``.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402,F401  (threads first)

BENCHMARKS = ("eval", "batched", "sweep", "pareto", "scaling", "peer", "solver")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes, few repeats: a smoke run")
    ap.add_argument("--only", nargs="+", choices=BENCHMARKS, default=list(BENCHMARKS))
    a = ap.parse_args(argv)
    print(f"machine: {common.machine()}\n", flush=True)
    for name in a.only:
        t = time.perf_counter()
        print(f"\n# {name}\n", flush=True)
        if name == "eval":
            import eval_bench
            eval_bench.main(a.quick)
        elif name == "batched":
            import batched_bench
            batched_bench.main(a.quick)
        elif name == "sweep":
            import sweep
            sweep.main(a.quick, budget=120.0 if a.quick else 570.0)
        elif name == "pareto":
            import pareto
            pareto.main(a.quick)
        elif name == "scaling":
            import scaling
            scaling.main(a.quick)
        elif name == "peer":
            import peer
            peer.main(a.quick)
        elif name == "solver":
            import solver
            solver.main(a.quick, cap=20.0 if a.quick else 60.0)
        print(f"\n({name}: {time.perf_counter() - t:.0f} s; results in {common.RESULTS})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
