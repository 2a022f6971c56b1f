# An L-shaped corridor 4.3 m wide (between the inner wall faces), closed at both ends.
# The truck drives round the corner to the pallet at the end of one arm and takes it
# round the corner again, backing out, to the dead end of the other.
name: corridor_4_3m
bounds: [-16.0, -3.0, 3.0, 16.0]
resolution: 0.1
forklift:
  pose: [-10.0, 0.0, 0.0]
pallets:
  - {id: P1, pose: [0.0, 14.2, 1.5708], movable: true}
obstacles:
  - {kind: wall, start: [-15.2, -2.25], end: [2.35, -2.25], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-15.2, 2.25], end: [-2.25, 2.25], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-2.25, 2.25], end: [-2.25, 15.2], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [2.25, -2.25], end: [2.25, 15.2], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-15.1, -2.25], end: [-15.1, 2.25], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-2.25, 15.1], end: [2.25, 15.1], thickness: 0.2, height: 4.0}
task:
  pallet: P1
  goal: [-14.2, 0.0, 0.0]
