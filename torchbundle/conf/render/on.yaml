# The figure bundle.png: side and end view side by side, coloured by a point field.
enabled: true
field: curvature
hide_stiff_in_end_view: false
