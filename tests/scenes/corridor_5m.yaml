# A closed corridor 5.0 m wide (between the inner wall faces). The truck faces away from
# the pallet, which stands at the far end behind it: it has to turn round in the corridor,
# where a turn on its minimum radius sweeps about 6 m, so it backs and fills.
name: corridor_5m
bounds: [-16.0, -3.0, 16.0, 3.0]
resolution: 0.1
forklift:
  pose: [-4.0, 0.0, 0.0]
pallets:
  - {id: P1, pose: [-14.2, -1.2, 0.0], movable: true}
obstacles:
  - {kind: wall, start: [-15.9, 2.6], end: [15.9, 2.6], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-15.9, -2.6], end: [15.9, -2.6], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-15.1, -2.5], end: [-15.1, 2.5], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [15.1, -2.5], end: [15.1, 2.5], thickness: 0.2, height: 4.0}
task:
  pallet: P1
  goal: [-14.2, 1.2, 0.0]
