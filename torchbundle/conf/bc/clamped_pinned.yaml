# Clamped and pinned together (docs/model.md §4).
defaults:
  - /term_catalogue@conditions.clamped: clamped
  - /term_catalogue@conditions.pinned: pinned
kind: clamped_pinned
