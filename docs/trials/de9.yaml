# DE-9 D-subminiature, shell size E: a trapezoid with 10° sides (asymmetric, mirror only).
# Male shell about 16.3 mm wide at the top, 7.9 mm tall; female shell opening a little larger.
name: de9
description: DE-9 male shell into a female D-sub
peg:
  outline:
    shape: polygon
    points_mm: [[-8.15, 3.95], [8.15, 3.95], [6.76, -3.95], [-6.76, -3.95]]
  tip_chamfer_mm: 0.2
hole:
  opening:
    shape: polygon
    points_mm: [[-8.35, 4.1], [8.35, 4.1], [6.9, -4.1], [-6.9, -4.1]]
  chamfer_mm: 0.3
  depth_mm: 6.0
process:
  insertion_force_n: 20.0
