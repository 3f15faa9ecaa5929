"""Optional dependencies: a missing one is a one-line error naming the extra.

Rendering (PyVista/VTK), the analysis figures (matplotlib) and the GIF
(imageio) are the ``render`` extra: ``pip install 'torchbundle[render]'``.
"""
from __future__ import annotations

import importlib

#: The extra that provides each optional top-level module.
EXTRAS = {"pyvista": "render", "vtk": "render", "matplotlib": "render", "imageio": "render",
          "hydra_plugins.hydra_submitit_launcher": "cluster", "hydra_plugins.hydra_joblib_launcher": "cluster"}


class MissingOptionalDependency(ImportError):
    """An optional package is not installed; the message names the extra that installs it."""


def require(module: str, purpose: str = ""):
    """Import ``module`` (e.g. ``"pyvista"``, ``"imageio.v2"``), or raise
    :class:`MissingOptionalDependency` with one line naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        top = module.split(".")[0]
        extra = EXTRAS.get(module, EXTRAS.get(top, "render"))
        what = f" ({purpose})" if purpose else ""
        raise MissingOptionalDependency(
            f"{top} is not installed{what}: pip install 'torchbundle[{extra}]'") from exc


def figure(**kwargs):
    """A matplotlib ``Figure`` on an Agg canvas, without pyplot: the caller's
    backend (a notebook's, say) is left as it is."""
    mfig = require("matplotlib.figure", "figures")
    agg = require("matplotlib.backends.backend_agg", "figures")
    fig = mfig.Figure(**kwargs)
    agg.FigureCanvasAgg(fig)
    return fig
