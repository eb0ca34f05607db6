# A triangular drive: an equilateral triangle, 6 mm sides (120° symmetric).
name: tri
description: triangular drive into its socket
peg:
  outline:
    shape: polygon
    points_mm: [[0.0, 3.464], [-3.0, -1.732], [3.0, -1.732]]
  tip_chamfer_mm: 0.2
hole:
  opening:
    shape: polygon
    points_mm: [[0.0, 3.614], [-3.13, -1.807], [3.13, -1.807]]
  chamfer_mm: 0.25
  depth_mm: 8.0
process:
  insertion_force_n: 4.0
