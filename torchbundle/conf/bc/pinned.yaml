# The end node keeps its cross-section position (docs/model.md §4, thesis 5.35).
defaults:
  - /term_catalogue@conditions.pinned: pinned
kind: pinned
