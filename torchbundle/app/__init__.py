"""The application layer: the command line around the library.

``torchbundle`` (the library) builds and solves models; this package turns a
Hydra config into a scene, runs it, writes its files, and gathers a sweep:

* :mod:`.main`: ``python -m torchbundle`` / the ``torchbundle`` script
  (``@hydra.main`` on the packaged ``torchbundle/conf``);
* :mod:`.config`: the typed schema of every config key;
* :mod:`.cli`: building a scene from a config, solving it, writing and
  resuming its outputs (:func:`.cli.run`);
* :mod:`.jobs`: the analysis jobs (``job=torchbundle.app.jobs.<name>``);
* :mod:`.collect`: ``torchbundle-collect``, a sweep's table.

The library never imports this package (``tests/test_layers.py`` checks).
"""
