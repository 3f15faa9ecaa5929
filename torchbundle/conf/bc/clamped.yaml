# Both end edges clamped along +x (docs/model.md §4, the thesis's penalty clamp).
defaults:
  - /term_catalogue@conditions.clamped: clamped
kind: clamped
