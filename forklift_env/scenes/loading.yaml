# A loading area: a dock wall with three dock doors (gaps), a row of staged pallets, boxes
# and columns. The task pallet stands among the staged pallets and goes to a dock door.
name: loading
bounds: [-10.0, -9.0, 10.0, 9.0]
resolution: 0.1
forklift:
  pose: [-6.5, -5.0, 1.5708]
pallets:
  - {id: L1, pose: [0.0, -5.0, 1.5708], movable: true}
  - {id: L0, pose: [-1.4, -5.0, 1.5708], movable: false}
  - {id: L2, pose: [1.4, -5.0, 1.5708], movable: false}
  - {id: L3, pose: [5.5, -5.0, 1.5708], movable: false}
obstacles:
  - {kind: wall, start: [-9.8, 8.0], end: [-5.5, 8.0], thickness: 0.3, height: 5.0}
  - {kind: wall, start: [-2.5, 8.0], end: [2.5, 8.0], thickness: 0.3, height: 5.0}
  - {kind: wall, start: [5.5, 8.0], end: [9.8, 8.0], thickness: 0.3, height: 5.0}
  - {kind: wall, start: [-9.8, -8.8], end: [9.8, -8.8], thickness: 0.2, height: 5.0}
  - {kind: column, center: [-4.0, -0.5], size: [0.5, 0.5], height: 5.0}
  - {kind: column, center: [4.0, -0.5], size: [0.5, 0.5], height: 5.0}
  - {kind: box, center: [8.0, -2.0], size: [1.2, 1.2, 1.0], yaw: 0.0}
  - {kind: box, center: [-8.5, 3.0], size: [1.0, 2.0, 1.2], yaw: 0.0}
  - {kind: rack, center: [8.8, 3.5], size: [4.0, 1.1, 3.0], yaw: 1.5708, levels: 2}
task:
  pallet: L1
  goal: [4.0, 5.5, 1.5708]
