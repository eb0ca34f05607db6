name: twokey
description: round insert with two coding keys 120 deg apart (no symmetry)
peg:
  outline:
    shape: composite
    union: [{shape: circle, diameter_mm: 7.0}]
    subtract: [{shape: rectangle, width_mm: 1.4, height_mm: 1.4, center_mm: [0.0, -3.3]},
               {shape: rectangle, width_mm: 1.4, height_mm: 1.4, center_mm: [2.858, 1.65]}]
  tip_chamfer_mm: 0.2
hole:
  opening:
    shape: composite
    union: [{shape: circle, diameter_mm: 7.2}]
    subtract: [{shape: rectangle, width_mm: 1.2, height_mm: 1.3, center_mm: [0.0, -3.45]},
               {shape: rectangle, width_mm: 1.2, height_mm: 1.2, center_mm: [2.988, 1.725]}]
  chamfer_mm: 0.25
  depth_mm: 8.0
process:
  insertion_force_n: 5.0
