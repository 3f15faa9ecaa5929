# torchbundle command line: `python -m torchbundle [group=option] [key=value ...]`.
# The schema (torchbundle/app/config.py) types every key; the values below and in
# the group files are the defaults of a scene, recorded once (the term catalogue
# interpolates material.* and loads.*).
#
# Your own configs: add a folder to the search path, e.g.
#   python -m torchbundle 'hydra.searchpath=[file:///abs/path/myconf]' experiment=my_scene
# finds myconf/experiment/my_scene.yaml (and myconf/lattice/..., etc.) beside these.
defaults:
  - torchbundle_schema
  - lattice: axisymmetric
  - bc: clamped_clamped
  # the material: per_length (the recalibrated defaults) or thesis_per_node (the
  # 2026 per-node calibration in the thesis's form; docs/calibration.md)
  - material: per_length
  - solver: auto
  - render: "on"
  # The scene's built-in energy terms, instantiated from the catalogue; a term whose
  # coefficients are all zero (an absent load) is left out of the model.
  - term_catalogue@scene_terms.bending: bending
  - term_catalogue@scene_terms.springs: springs
  - term_catalogue@scene_terms.non_overlap: non_overlap
  - term_catalogue@scene_terms.axial: axial
  - term_catalogue@scene_terms.pinch: pinch
  - term_catalogue@scene_terms.radial_pinch: radial_pinch
  - term_catalogue@scene_terms.rotation: rotation
  - _self_
  - experiment: null

name: default
seed: 0
dtype: float64

# Loads of the default scene (docs/model.md §3): a compressed, radially pinched bundle,
# the thesis's N_x = 0.4 and N_p = 0.1 (per node, read at material.thesis_n).
loads:
  nx: 0.4
  ny: 0.0
  nz: 0.0
  np: ${tb_per_node:0.1}
  nrot: 0.0

hydra:
  run:
    # the pid: two runs started in the same second (a shell loop with &) get two folders
    dir: outputs/${name}/${now:%Y-%m-%d_%H-%M-%S}_${tb_pid:}
  sweep:
    dir: multirun/${name}/${now:%Y-%m-%d_%H-%M-%S}
    # One folder per scene named by its overrides, so a rerun of the same
    # sweep into the same hydra.sweep.dir finds (and skips) finished scenes.
    subdir: ${tb_dirname:${hydra.job.override_dirname}}
  job_logging:
    handlers:
      file:
        # A folder that cannot hold the log (read-only, full) gets one warning, not a crash.
        class: torchbundle.app.main.SafeFileHandler
  job:
    # The log file is <run dir>/torchbundle.log (not __main__.log).
    name: torchbundle
    config:
      override_dirname:
        exclude_keys: [resume, threads, outdir]
