# A 6 mm D-cut shaft into its bore: a circle with one flat 0.5 mm deep (no rotational symmetry).
name: dshaft
description: D-cut 6 mm shaft into a D bore
peg:
  outline:
    shape: composite
    union: [{shape: circle, diameter_mm: 6.0}]
    subtract: [{shape: rectangle, width_mm: 7.0, height_mm: 1.0, center_mm: [0.0, 3.0]}]
  tip_chamfer_mm: 0.2
hole:
  opening:
    shape: composite
    union: [{shape: circle, diameter_mm: 6.15}]
    subtract: [{shape: rectangle, width_mm: 7.0, height_mm: 0.9, center_mm: [0.0, 3.1]}]
  chamfer_mm: 0.25
  depth_mm: 8.0
process:
  insertion_force_n: 5.0
