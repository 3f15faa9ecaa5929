# Pinned-pinned: the far end node keeps its cross-section position (thesis 5.35; the base
# node is fixed by construction), both ends free to turn. Euler load π²B/L² (docs/model.md §4).
defaults:
  - /term_catalogue@conditions.pinned: pinned
kind: pinned_pinned
