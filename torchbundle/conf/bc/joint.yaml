# Clamped ends as a fixed tangent beyond each end (ClampedJoint, docs/model.md §4): O(1/n^2) Euler loads.
defaults:
  - /term_catalogue@conditions.clamped: clamped_joint
kind: joint
