"""Issue 21: on the 15 thesis scenes (the command line's defaults, n = 12) the
matrix-free Newton-Krylov reaches the minima of the assembled Newton.

From the scene's seed both methods end in certified minima. Where the
landscape has one basin for that start they are the same minimum, to 1e-10
in energy; on the multistable scenes (docs/calibration.md: 6.6, 8.4-8.7)
the two paths may end in different certified minima, so there the
assembled Newton is started at Newton-Krylov's state and must stay at it
(it is a minimum of the same energy, not an artefact of the method)."""
import pytest
import torch
from hydra import compose, initialize_config_dir

import torchbundle as tb
from torchbundle.app import cli

SCENES = sorted(p.stem for p in (cli.CONF_DIR / "experiment" / "thesis").glob("*.yaml"))
MULTISTABLE = {"fig6_6_breakthrough", "fig8_4_torsional", "fig8_5_torsional", "fig8_6_breakthrough",
               "fig8_7_breakthrough"}


def scene(name):
    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=[f"experiment=thesis/{name}", "render=off"])
    model = cli.build_model(cfg)
    return model, model.initial_state(int(cfg.seed), float(cfg.solver.amplitude))


def same(a, b) -> bool:
    return abs(float(a.energy) - float(b.energy)) <= 1e-10 * max(1.0, abs(float(b.energy)))


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_newton_krylov_reaches_the_assembled_newtons_minimum(name):
    torch.manual_seed(0)
    model, q0 = scene(name)
    nk = tb.minimize(model, q0, method="newton_krylov", gtol=1e-10)
    direct = tb.minimize(model, q0, method="newton", gtol=1e-10)
    assert nk.status == "converged" and direct.status == "converged", (nk.message, direct.message)
    if name not in MULTISTABLE:
        assert same(nk, direct), (float(nk.energy), float(direct.energy))
    else:
        polish = tb.minimize(model, nk.q, method="newton", gtol=1e-10)
        assert polish.status == "converged" and same(polish, nk), (float(polish.energy), float(nk.energy))
        assert float((model.positions(polish.q) - model.positions(nk.q)).abs().max()) < 1e-6
