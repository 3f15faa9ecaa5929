"""docs/convergence.png from experiments/convergence/results.json (matplotlib object API, no pyplot)."""
from __future__ import annotations

import json
import pathlib

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

HERE = pathlib.Path(__file__).parent
ROOT = HERE.parent.parent


def main():
    rows = json.loads((HERE / "results.json").read_text())
    scenes = sorted({r["scene"] for r in rows})
    qty = [("energy_per_length", "energy / length"), ("end_shortening", "mean end shortening"),
           ("pinch_depth", "max pinch depth")]
    fig = Figure(figsize=(11, 3.2 * len(scenes)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(scenes), len(qty), squeeze=False)
    for i, sc in enumerate(scenes):
        rs = [r for r in rows if r["scene"] == sc]
        for j, (key, label) in enumerate(qty):
            ax = axes[i][j]
            for seed, marker in ((0, "o"), (1, "s"), (2, "^")):
                pts = sorted((r["n"], r[key], r["converged"], r["label"]) for r in rs if r["seed"] == seed)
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
        axes[i][-1].text(1.02, 0.5, "\n".join(sorted({f"n={r['n']} seed {r['seed']}: {r['label']}"
                                                       + ("" if r["converged"] else " (not conv.)")
                                                       for r in rs})),
                         transform=axes[i][-1].transAxes, fontsize=7, va="center")
    fig.suptitle("Per-length coefficients held fixed while n is refined (filled: converged, hollow red: "
                 "stopped at the time limit); marker = seed", fontsize=10)
    out = ROOT / "docs" / "convergence.png"
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    main()
