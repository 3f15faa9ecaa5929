"""Make docs/containment_before.png and docs/containment_after.png.

The breakthrough scene of tests/test_containment.py (axisymmetric 3×8,
n = 12, the literal reading of docs/model.md §7, radial pinch N_p = 0.2), solved
from the same seed-0 start without and with ``Containment(10, margin=0.05)``.
Each image: left, the end view down the axis with the stiff sheath drawn
grey (torchbundle.render); right, the cross-section at the node layer with
the most breakthrough: the sheath curve through the boundary nodes and the
interior nodes, red where outside. Prints how many interior nodes end
outside the sheath.

    OMP_NUM_THREADS=1 python docs/containment_figures.py
"""
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import torchbundle as tb  # noqa: E402
from torchbundle.energy.containment import sheath_radius  # noqa: E402
from torchbundle.render import render_figure  # noqa: E402

torch.set_num_threads(1)
DOCS = Path(__file__).resolve().parent


def model(containment: bool) -> tb.Model:
    lat = tb.AxisymmetricLattice(3, 8, 12, 2.6)
    terms = [tb.Bending(0.01, 0.1), tb.Springs(1e-4), tb.NonOverlap(1e-3, 1.0), tb.RadialPinchLoad(0.2)]
    if containment:
        terms.append(tb.Containment(10.0, margin=0.05))
    return tb.Model(lat, terms, boundary=[tb.Clamped(10.0), tb.Pinned(10.0)])


def cross_section(ax, m, q, probe, k):
    x = m.positions(q).detach()[:, k, 1:]
    ring = x[probe.ring]
    c = ring.mean(0)
    ang = torch.linspace(-np.pi, np.pi, 721, dtype=torch.float64)
    dirs = torch.stack((torch.cos(ang), torch.sin(ang)), -1)
    rho_b, _ = sheath_radius(dirs * 1e-3, ring - c)
    curve = (c + dirs * rho_b[:, None]).numpy()
    ax.plot(curve[:, 0], curve[:, 1], color="grey", lw=1.5, label="sheath (Containment's curve)")
    ax.plot(*ring.numpy().T, "o", color="grey", ms=7, label="sheath filaments")
    inner = x[probe.interior].numpy()
    ex = probe.excess(m.geometry(q))[:, k - 1].detach().numpy()
    ax.plot(*inner[ex <= 0].T, "o", color="tab:blue", ms=6, label="interior, inside")
    if (ex > 0).any():
        ax.plot(*inner[ex > 0].T, "o", color="tab:red", ms=6, label="interior, outside")
    ax.set_aspect("equal")
    ax.set_xlabel("y")
    ax.set_ylabel("z")
    ax.set_title(f"cross-section at node layer k = {k}: {int((ex > 0).sum())} of {len(ex)} interior nodes outside")
    ax.legend(loc="upper right", fontsize=7)


def main():
    probe = tb.Model(tb.AxisymmetricLattice(3, 8, 12, 2.6), [tb.Containment(1.0, margin=0.0)]).term("containment")
    for containment, out in ((False, "containment_before.png"), (True, "containment_after.png")):
        m = model(containment)
        res = tb.minimize(m, m.initial_state(0), method="scipy", gtol=1e-5, max_iter=5000)
        ex = probe.excess(m.geometry(res.q))
        print(f"containment={containment}: converged={bool(res.converged)} iterations={int(res.iterations)} "
              f"energy={res.energy.item():.6f} interior nodes outside the sheath: {int((ex > 0).sum())}/{ex.numel()}"
              f" (largest excess {ex.max().item():.3f})")
        if not containment:
            k = int((ex > 0).sum(0).argmax()) + 1  # the layer with most breakthrough, shown in both
        with tempfile.TemporaryDirectory() as tmp:
            png = render_figure(m, res.q, Path(tmp) / "end.png", field="radial_displacement", views=("end",),
                                size=(760, 600), title="end view (sheath: light outline at every node layer)")
            end = plt.imread(png)
        fig, (a0, a1) = plt.subplots(1, 2, figsize=(12, 5.6))
        a0.imshow(end)
        a0.axis("off")
        cross_section(a1, m, res.q, probe, k)
        fig.suptitle(f"radial pinch N_p = 0.2, {'with' if containment else 'without'} Containment(10, margin=0.05)")
        fig.tight_layout()
        fig.savefig(DOCS / out, dpi=90)
        plt.close(fig)


if __name__ == "__main__":
    main()
