# @package _global_
# A user-written energy term placed by Hydra: the confining tube of
# experiments/custom_term/confining_tube.py around the thesis's Figure 8.6
# scene (axisymmetric 5x15, Nx = 0.6, Np = 0: spokes of filaments bulge out,
# "breakthrough buckling"), which the tube stops 0.02 outside the sheath;
# plus the built-in sheath containment taken from the conf/term_catalogue.
# Run from the repository root (which makes experiments.custom_term
# importable):  python -m torchbundle experiment=custom_term
defaults:
  # conf/term_catalogue/containment.yaml, placed under params so that terms can list it.
  - /term_catalogue@params.term_library.containment: containment
  # measured and documented with the 2026 per-node calibration (docs/calibration.md)
  - override /material: thesis_per_node
  - override /lattice: axisymmetric
  - override /bc: clamped_clamped

name: custom_term
loads:
  nx: 0.6
  np: 0.0
terms:
  - _target_: experiments.custom_term.confining_tube.ConfiningTube
    c: 100.0
    clearance: 0.02
  - ${params.term_library.containment}
