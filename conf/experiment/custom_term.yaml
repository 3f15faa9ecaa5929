# @package _global_
# A user-written energy term placed by Hydra: the confining tube of
# experiments/custom_term/confining_tube.py around a radially pinched
# bundle, plus the built-in sheath containment taken from the conf/terms
# catalogue. Run from the repository root (which makes experiments.custom_term
# importable):  python -m torchbundle experiment=custom_term
defaults:
  # conf/terms/containment.yaml, placed under params so that terms can list it.
  - /terms@params.term_library.containment: containment
  - override /lattice: axisymmetric
  - override /bc: pinned

name: custom_term
lattice:
  l: 3
  m: 8
  n: 12
  length: 6.0
loads:
  nx: 0.0
  np: 0.2
terms:
  - _target_: experiments.custom_term.confining_tube.ConfiningTube
    c: 100.0
    clearance: 0.02
  - ${params.term_library.containment}
