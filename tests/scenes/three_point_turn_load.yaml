# A closed corridor 6.0 m wide. The pallet stands at the west end, its goal at the east
# end: carrying it, the truck (4.2 m from counterweight to pallet front) must turn round,
# and a turn on its minimum radius with the load sweeps about 6.4 m: a three-point turn.
name: three_point_turn_load
bounds: [-16.0, -3.5, 16.0, 3.5]
resolution: 0.1
forklift:
  pose: [-8.0, 0.0, 3.1416]
pallets:
  - {id: P1, pose: [-14.2, 0.0, 0.0], movable: true}
obstacles:
  - {kind: wall, start: [-15.9, 3.1], end: [15.9, 3.1], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-15.9, -3.1], end: [15.9, -3.1], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-15.1, -3.0], end: [-15.1, 3.0], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [15.1, -3.0], end: [15.1, 3.0], thickness: 0.2, height: 4.0}
task:
  pallet: P1
  goal: [14.2, 0.0, 0.0]
