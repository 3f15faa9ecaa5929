# ClampedJoint and pinned together (docs/model.md §4).
defaults:
  - /term_catalogue@conditions.clamped: clamped_joint
  - /term_catalogue@conditions.pinned: pinned
kind: joint_pinned
