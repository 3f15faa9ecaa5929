# Off-screen PNG renders (side and end view) coloured by a point field.
enabled: true
field: curvature
hide_stiff_in_end_view: true
