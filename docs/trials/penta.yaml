name: penta
description: pentagon security drive (72 deg symmetric)
peg:
  outline: {shape: polygon, points_mm: [[0.0, 3.0], [-2.853, 0.927], [-1.763, -2.427], [1.763, -2.427], [2.853, 0.927]]}
  tip_chamfer_mm: 0.2
hole:
  opening: {shape: polygon, points_mm: [[0.0, 3.09], [-2.939, 0.955], [-1.816, -2.5], [1.816, -2.5], [2.939, 0.955]]}
  chamfer_mm: 0.25
  depth_mm: 8.0
process:
  insertion_force_n: 4.0
