"""docs/convergence.png from experiments/convergence/results.json (matplotlib object API, no pyplot),
and the markdown table of experiments/convergence/README.md with the observed orders
(``log2(|v_n - v_2n| / |v_2n - v_4n|)`` over each three consecutive n, seed means of the
certified minima; a solve that is not one is drawn hollow red and left out of the table)."""
from __future__ import annotations

import json
import pathlib

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

HERE = pathlib.Path(__file__).parent
ROOT = HERE.parent.parent


QTY = [("energy_per_length", "energy / length"), ("end_shortening", "mean end shortening"),
       ("pinch_depth", "max pinch depth")]


def table(rows):
    import math

    lines = []
    for sc in sorted({r["scene"] for r in rows}):
        rs = [r for r in rows if r["scene"] == sc and r["status"] == "converged"]  # certified minima only
        ns = sorted({r["n"] for r in rs})
        lines.append(f"| {sc} | | " + " | ".join(f"n = {n}" for n in ns) + " | observed order |")
        lines.append("| --- | --- | " + " | ".join("---" for _ in ns) + " | --- |")
        for key, label in QTY:
            v = [sum(r[key] for r in rs if r["n"] == n) / sum(1 for r in rs if r["n"] == n) for n in ns]
            orders = []
            for i in range(len(v) - 2):
                a, b = abs(v[i] - v[i + 1]), abs(v[i + 1] - v[i + 2])
                orders.append(f"{math.log2(a / b):.2f}" if a > 0 and b > 0 else "-")
            lines.append(f"| | {label} | " + " | ".join(f"{x:.6f}" for x in v) + " | " + ", ".join(orders) + " |")
        labs = []
        for n in ns:
            g = sorted((r for r in rs if r["n"] == n), key=lambda r: r["seed"])
            labs.append("; ".join(f"s{r['seed']} {r['label']}{' (alt.)' if r['alternating'] else ''} "
                                  f"{''.join('+' if h > 0 else '-' if h < 0 else '0' for h in r['ring_handedness'])} "
                                  f"{r['status']}" for r in g))
        lines.append("| | seeds: label, ring senses, status | " + " | ".join(labs) + " | |")
    return "\n".join(lines)


def main():
    rows = json.loads((HERE / "results.json").read_text())
    print(table(rows))
    scenes = sorted({r["scene"] for r in rows})
    qty = QTY
    fig = Figure(figsize=(14, 3.2 * len(scenes)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(scenes), len(qty) + 1, squeeze=False)
    for i, sc in enumerate(scenes):
        rs = [r for r in rows if r["scene"] == sc]
        for j, (key, label) in enumerate(qty):
            ax = axes[i][j]
            for seed, marker in ((0, "o"), (1, "s"), (2, "^")):
                pts = sorted((r["n"], r[key], r["status"] == "converged", r["label"]) for r in rs
                             if r["seed"] == seed)
                if not pts:
                    continue
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", color="0.6", lw=0.8)
                for n, v, ok, lab in pts:
                    ax.plot([n], [v], marker, color="C0" if ok else "C3", mfc="C0" if ok else "none",
                            label=None)
            ax.set_xscale("log", base=2)
            ax.set_xticks(sorted({r["n"] for r in rs}))
            ax.set_xticklabels([str(n) for n in sorted({r["n"] for r in rs})])
            ax.set_xlabel("n (edges per filament)")
            ax.set_ylabel(label)
            if j == 0:
                labs = ", ".join(f"n={r['n']} s{r['seed']}: {r['label']}" for r in sorted(rs, key=lambda r: (r["n"], r["seed"])))
                ax.set_title(sc, loc="left", fontsize=10)
        # the observed order: |v_n - v_2n| (seed means of the certified minima) against n, beside n^-2
        ax = axes[i][-1]
        rs = [r for r in rs if r["status"] == "converged"]
        ns = sorted({r["n"] for r in rs})
        for (key, label), marker in zip(qty, "osd"):
            v = [sum(r[key] for r in rs if r["n"] == n) / sum(1 for r in rs if r["n"] == n) for n in ns]
            d = [abs(a - b) / max(abs(b), 1e-300) for a, b in zip(v, v[1:])]
            pts = [(n, x) for n, x in zip(ns, d) if x > 0]
            if pts:
                ax.loglog([p[0] for p in pts], [p[1] for p in pts], marker + "-", ms=5, lw=0.8, label=label)
        ref = [n for n in ns[:-1]]
        if ref:
            ax.loglog(ref, [0.1 * (ref[0] / n) ** 2 for n in ref], "k--", lw=0.8, label="slope −2")
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_xticks(ns[:-1])
        ax.set_xticklabels([str(n) for n in ns[:-1]])
        ax.set_xlabel("n (difference to 2n)")
        ax.set_ylabel("|v(n) − v(2n)| / |v(2n)|")
        ax.legend(fontsize=7)
    fig.suptitle("The command line's per-length defaults held fixed while n is refined (filled: certified "
                 "minimum, hollow red: not); marker = seed", fontsize=10)
    out = ROOT / "docs" / "convergence.png"
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    main()
