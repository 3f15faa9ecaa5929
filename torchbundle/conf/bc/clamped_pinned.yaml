# Clamped-pinned: the base edge clamped along +x, the far end pinned (free to turn).
# Euler load ≈ 2.046π²B/L² (4.4934²B/L², docs/model.md §4). bc.clamp=joint: ClampedJoint.
defaults:
  - /term_catalogue@conditions.clamped: clamp
  - /term_catalogue@conditions.pinned: pinned
kind: clamped_pinned
conditions:
  clamped:
    end: base
