# Clamped and pinned together (docs/model.md §4).
kind: clamped_pinned
