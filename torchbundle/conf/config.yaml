# torchbundle command line: `python -m torchbundle [group=option] [key=value ...]`.
# The schema (torchbundle/config.py) types every key; the values below and in
# the group files are the defaults of a scene, recorded once.
defaults:
  - torchbundle_schema
  - lattice: axisymmetric
  - bc: clamped_pinned
  - solver: lbfgs
  - render: "on"
  - _self_
  - experiment: null

name: default
seed: 0
dtype: float64

# Stiffnesses and penalties (docs/model.md §3-4, §6).
material:
  b_int: 0.01
  b_ext: 0.1
  k: 0.07
  c1: 1.0e-3
  c2: 4.0
  c3: 100.0

# Loads of the default scene (docs/model.md §3): a compressed, radially pinched bundle.
loads:
  nx: 0.4
  ny: 0.0
  nz: 0.0
  np: 0.1
  nrot: 0.0

hydra:
  run:
    dir: outputs/${name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${name}/${now:%Y-%m-%d_%H-%M-%S}
    # One folder per scene named by its overrides, so a rerun of the same
    # sweep into the same hydra.sweep.dir finds (and skips) finished scenes.
    subdir: ${tb_dirname:${hydra.job.override_dirname}}
  job:
    # The log file is <run dir>/torchbundle.log (not __main__.log).
    name: torchbundle
    config:
      override_dirname:
        exclude_keys: [resume, threads, outdir]
