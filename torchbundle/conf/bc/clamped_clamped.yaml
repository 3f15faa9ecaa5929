# Clamped-clamped (the thesis's column, 5.35-5.36): both end edges clamped along +x and the
# far end pinned to its cross-section position. Euler load 4π²B/L² (docs/model.md §4).
# bc.clamp=joint: the O(1/n^2) ClampedJoint instead of the thesis's penalty clamp.
defaults:
  - /term_catalogue@conditions.clamped: clamp
  - /term_catalogue@conditions.pinned: pinned
kind: clamped_clamped
