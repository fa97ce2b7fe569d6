# Calm air over gravel, with a 3 m x 8 m textureless patch (fresh concrete) across the corridor
# mission's path at 9 m north: the optical flow loses its features there.
scenario_version: 1
name: textureless-patch
seed: 4
camera:
  floor: gravel
  zones:
    - {kind: uniform, center_ne_m: [9.0, 0.0], size_ne_m: [3.0, 8.0]}
