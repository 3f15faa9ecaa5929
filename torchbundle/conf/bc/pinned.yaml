# The end node keeps its cross-section position (MODEL.md §4, thesis 5.35).
kind: pinned
