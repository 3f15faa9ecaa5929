# Clamped-free (the cantilever): the base edge clamped along +x, the far end free.
# Euler load π²B/(4L²) (docs/model.md §4). bc.clamp=joint: ClampedJoint.
defaults:
  - /term_catalogue@conditions.clamped: clamp
kind: clamped_free
conditions:
  clamped:
    end: base
