# Rack aisles: a 5.4 m working aisle between two double rows of pallet racks (back to
# back), with cross aisles at both ends. The task pallet stands in the aisle in front of a
# rack bay; it goes to the marshalling area at the end of the far cross aisle.
name: aisles
bounds: [-12.0, -10.0, 12.0, 10.0]
resolution: 0.1
forklift:
  pose: [-9.5, 0.0, 0.0]
pallets:
  - {id: P1, pose: [-2.0, -0.8, 0.0], movable: true}
  - {id: S1, pose: [10.5, -6.0, 1.5708], movable: false}
  - {id: S2, pose: [10.5, -7.4, 1.5708], movable: false}
obstacles:
  - {kind: wall, start: [-11.8, -9.8], end: [11.8, -9.8], thickness: 0.2, height: 6.0}
  - {kind: wall, start: [-11.8, 9.8], end: [11.8, 9.8], thickness: 0.2, height: 6.0}
  - {kind: wall, start: [11.8, -9.8], end: [11.8, 9.8], thickness: 0.2, height: 6.0}
  - {kind: rack, center: [0.0, -3.25], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: rack, center: [0.0, -4.45], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: rack, center: [0.0, 3.25], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: rack, center: [0.0, 4.45], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: rack, center: [0.0, -8.6], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: rack, center: [0.0, 8.6], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: column, center: [9.0, 5.0], size: [0.5, 0.5], height: 6.0}
  - {kind: column, center: [-9.0, 5.0], size: [0.5, 0.5], height: 6.0}
  - {kind: box, center: [-10.5, -7.5], size: [1.2, 1.0, 1.5], yaw: 0.3}
task:
  pallet: P1
  goal: [9.0, -1.0, 1.5708]
