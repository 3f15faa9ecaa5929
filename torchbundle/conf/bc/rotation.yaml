# The rotation scenes (thesis 6.2): both end edges clamped along +x and no pinned
# condition, so the far end can move sideways and turn. Euler load π²B/L² (clamped-guided,
# docs/model.md §4). bc.clamp=joint: ClampedJoint.
defaults:
  - /term_catalogue@conditions.clamped: clamp
kind: rotation
