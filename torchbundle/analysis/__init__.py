"""Behaviour analysis: measures of a deformed bundle and a behaviour label.

``tb.analysis.classify(model, q)`` labels each scene (straight, pinched,
internal_buckling, breakthrough, torsional_buckling, rotated) and returns
the measures behind the label; :mod:`.measures` holds the measures
themselves (end shortening, deflections, pinch depth, twist, handedness,
breakthrough), each documented with its formula.
"""
from . import measures
from .classify import LABELS, Classification, Thresholds, classify, classify_positions
from .measures import (breakthrough, breakthrough_lines, buckling_direction, deflection, end_shortening, global_twist,
                       handedness, max_deflection, mean_radius, nonaffine_deflection, pinch_depth, pinch_profile,
                       radial_tangential, reference_radius, ring_index, twist_profile)

__all__ = ["measures", "LABELS", "Classification", "Thresholds", "classify", "classify_positions", "breakthrough",
           "breakthrough_lines",
           "buckling_direction", "deflection", "end_shortening", "global_twist", "handedness", "max_deflection",
           "mean_radius", "nonaffine_deflection", "pinch_depth", "pinch_profile", "radial_tangential",
           "reference_radius", "ring_index", "twist_profile"]
