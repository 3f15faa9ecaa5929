# No PNG renders (the .vtm for ParaView is still written).
enabled: false
