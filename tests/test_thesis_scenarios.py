"""Every thesis scenario (torchbundle/conf/experiment/thesis/) runs end to end at a reduced size.

The full-size runs and what they show are in the README's "Thesis scenarios"
table (experiments/calibration/run_scenarios.sh makes them); here each config
is solved on a small lattice so that a broken scenario fails the suite.
"""
import json
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from torchbundle.app import cli
from torchbundle.analysis.classify import LABELS

CONF = Path(__file__).resolve().parent.parent / "torchbundle" / "conf"
SCENES = sorted(p.stem for p in (CONF / "experiment" / "thesis").glob("*.yaml"))
# Reduced sizes: 3x3 Cartesian (one interior filament), 2 rings of 5 axisymmetric, n = 6.
REDUCED = {"cartesian": ["lattice.l=3", "lattice.m=3"], "axisymmetric": ["lattice.l=2", "lattice.m=5"]}
# The scenes whose reduced size shows the label of the full-size run (README, "Thesis scenarios").
KEEPS_ITS_LABEL = {"fig6_1_pinched": "pinched", "fig8_1_pinched": "pinched", "fig6_7_rotation": "rotated",
                   "fig6_8_rotation": "rotated", "fig6_11_divergence": "breakthrough",
                   "fig6_12_stiff_springs": "breakthrough"}


def test_all_fifteen_scenarios_are_there():
    assert len(SCENES) == 15


@pytest.mark.parametrize("scene", SCENES)
def test_scenario_runs_end_to_end_at_reduced_size(scene, tmp_path):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        full = compose(config_name="config", overrides=[f"experiment=thesis/{scene}"])
        kind = cli.build_lattice(full).kind
        cfg = compose(config_name="config", overrides=[
            f"experiment=thesis/{scene}", *REDUCED[kind], "lattice.n=6", "render=off",
            "solver.max_iter=3000", f"outdir={tmp_path}"])
    assert cfg.name == scene
    s = cli.run(cfg)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert (tmp_path / "result.npz").is_file()
    assert on_disk["energy"] == pytest.approx(s["energy"]) and np.isfinite(s["energy"])
    # the summary's label is the classification of the state it saved ...
    import torch

    import torchbundle as tb

    saved = torch.as_tensor(np.load(tmp_path / "result.npz")["q"])
    c = tb.analysis.classify(cli.build_model(cfg), saved)
    assert s["label"] in LABELS and s["label"] == c.label and s["alternating"] == c.alternating[0]
    # ... and where the reduced scene keeps the thesis's behaviour, it is that one (the rest of
    # the scenes need full size: test_recalibrated_defaults_show_the_thesis_behaviour, slow)
    if scene in KEEPS_ITS_LABEL:
        assert s["label"] == KEEPS_ITS_LABEL[scene], s["measures"]
    assert s["converged"], s["message"]
    # The scenario's own loads reach the model: each nonzero load is an assembled term.
    names = set(s["energies"])
    loads = full.loads
    assert (loads.nx != 0) == ("axial" in names)
    assert (loads.nrot != 0) == ("rotation" in names)
    if kind == "cartesian":
        assert (loads.ny != 0 or loads.nz != 0) == ("pinch" in names)
    else:
        assert (loads.np != 0) == ("radial_pinch" in names)


@pytest.mark.slow
@pytest.mark.parametrize("scene, label", [("fig6_1_pinched", "pinched"), ("fig8_1_pinched", "pinched"),
                                          ("fig6_5_breakthrough", "breakthrough"), ("fig6_7_rotation", "rotated")])
def test_recalibrated_defaults_show_the_thesis_behaviour(scene, label):
    """The recalibration's claim (docs/calibration.md, "Recalibrated"): at the command line's
    per-length defaults, full size, n = 12, seed 0, these scenes are certified minima with the
    thesis's label (6.1 and 8.1 were not pinched before it)."""
    import torchbundle as tb

    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(config_name="config", overrides=[f"experiment=thesis/{scene}", "render=off"])
    model = cli.build_model(cfg)
    res = tb.minimize(model, model.initial_state(0, float(cfg.solver.amplitude)), method="auto", gtol=1e-6)
    assert res.status == "converged" and bool(res.stable)
    assert tb.analysis.classify(model, res.q).label == label
