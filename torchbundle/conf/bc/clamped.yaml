# Both end edges clamped along +x (MODEL.md §4, the thesis's penalty clamp).
kind: clamped
