"""``python -m torchbundle`` / ``torchbundle``: the Hydra command line.

A thin ``@hydra.main`` around :func:`torchbundle.cli.run`. The configs live
in ``conf/`` at the repository root, ``../conf`` from this package (an
editable install keeps them there). The path is made absolute because Hydra
resolves a relative ``config_path`` against the package name, not the file,
when this module is imported by the console script.
"""
import os

import hydra

from . import config as _config  # noqa: F401  (registers the schema in the ConfigStore)
from .cli import run

CONFIG_PATH = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "conf"))


@hydra.main(config_path=CONFIG_PATH, config_name="config", version_base=None)
def main(cfg):
    return run(cfg)


if __name__ == "__main__":
    main()
