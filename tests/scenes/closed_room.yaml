# A room with no door holds the goal: no plan exists, and the search says so without
# expanding a node (the 2-D distance round the obstacles is infinite at the grasp).
name: closed_room
bounds: [-12.0, -6.0, 11.0, 6.0]
resolution: 0.1
forklift:
  pose: [6.0, -3.5, 1.5708]
pallets:
  - {id: P1, pose: [4.0, 2.0, 0.0], movable: true}
obstacles:
  - {kind: wall, start: [-11.5, -2.0], end: [-1.0, -2.0], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-11.5, 5.8], end: [-1.0, 5.8], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-11.5, -2.0], end: [-11.5, 5.8], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-1.0, -2.0], end: [-1.0, 5.8], thickness: 0.2, height: 4.0}
task:
  pallet: P1
  goal: [-6.0, 2.0, 1.5708]
