# A crowded dock: a row of staged pallets a hand's width (0.15 m) apart, boxes and columns
# in the yard, and a dock wall with one door 2.4 m wide, a staged pallet on each side of
# the goal just inside it.
name: crowded_dock
bounds: [-10.0, -8.0, 10.0, 8.0]
resolution: 0.1
forklift:
  pose: [-7.0, -5.0, 1.5708]
pallets:
  - {id: D1, pose: [0.0, -5.5, 1.5708], movable: true}
  - {id: D0, pose: [-0.95, -5.5, 1.5708], movable: false}
  - {id: D2, pose: [0.95, -5.5, 1.5708], movable: false}
  - {id: D3, pose: [1.9, -5.5, 1.5708], movable: false}
  - {id: D4, pose: [-1.9, -5.5, 1.5708], movable: false}
  - {id: G0, pose: [0.35, 5.4, 1.5708], movable: false}
  - {id: G1, pose: [3.65, 5.4, 1.5708], movable: false}
obstacles:
  - {kind: wall, start: [-9.8, 7.0], end: [0.8, 7.0], thickness: 0.3, height: 5.0}
  - {kind: wall, start: [3.2, 7.0], end: [9.8, 7.0], thickness: 0.3, height: 5.0}
  - {kind: wall, start: [-9.8, -7.8], end: [9.8, -7.8], thickness: 0.2, height: 5.0}
  - {kind: column, center: [-3.5, 0.5], size: [0.5, 0.5], height: 5.0}
  - {kind: column, center: [4.5, 0.5], size: [0.5, 0.5], height: 5.0}
  - {kind: box, center: [-6.0, 2.5], size: [1.2, 1.2, 1.0], yaw: 0.0}
  - {kind: box, center: [6.5, -2.5], size: [1.2, 1.0, 1.2], yaw: 0.4}
  - {kind: box, center: [0.5, 1.5], size: [1.6, 1.2, 1.0], yaw: 0.0}
  - {kind: rack, center: [8.8, 3.0], size: [4.0, 1.1, 3.0], yaw: 1.5708, levels: 2}
task:
  pallet: D1
  goal: [2.0, 5.6, 1.5708]
