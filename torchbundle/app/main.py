"""``python -m torchbundle`` / ``torchbundle``: the Hydra command line.

A thin ``@hydra.main`` around :func:`torchbundle.app.cli.run`. The configs
are packaged in ``torchbundle/conf`` (:data:`CONF_DIR`), so an installed
wheel carries them; outputs go under the working directory's ``outputs/``
(``multirun/`` for ``-m``).

Your own configs: put them in a folder and add it to Hydra's search path,
e.g. ``python -m torchbundle hydra.searchpath=[file:///abs/path/to/myconf]
experiment=my_scene`` (a folder ``myconf/experiment/my_scene.yaml`` is then
found beside the packaged experiments; ``pkg://mypackage.conf`` works for
configs inside an importable package).
"""
import hydra

from . import config as _config  # noqa: F401  (registers the schema in the ConfigStore)
from .cli import CONF_DIR, run


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base=None)
def _hydra_main(cfg):
    return run(cfg)


def main():
    """The console script's entry point."""
    return _hydra_main()


if __name__ == "__main__":
    main()
