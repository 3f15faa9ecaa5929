# Clamped and pinned together (MODEL.md §4).
kind: clamped_pinned
