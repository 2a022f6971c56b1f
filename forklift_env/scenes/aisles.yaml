# Rack aisles: two double-deep rows of pallet racks with a 4 m aisle between them and
# cross aisles at both ends. A pallet stands in the aisle's staging bay and must be taken to
# the floor position in front of the far rack.
name: aisles
bounds: [-12.0, -10.0, 12.0, 10.0]
resolution: 0.1
forklift:
  pose: [-9.0, 0.0, 0.0]
pallets:
  - {id: P1, pose: [-3.0, -1.0, 0.0], movable: true}
  - {id: S1, pose: [2.0, -4.45, 1.5708], movable: false}
  - {id: S2, pose: [3.4, -4.45, 1.5708], movable: false}
obstacles:
  - {kind: wall, start: [-11.8, -9.8], end: [11.8, -9.8], thickness: 0.2, height: 6.0}
  - {kind: wall, start: [-11.8, 9.8], end: [11.8, 9.8], thickness: 0.2, height: 6.0}
  - {kind: wall, start: [11.8, -9.8], end: [11.8, 9.8], thickness: 0.2, height: 6.0}
  - {kind: rack, center: [0.0, -6.0], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: rack, center: [0.0, -7.2], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: rack, center: [0.0, 6.0], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: rack, center: [0.0, 7.2], size: [14.0, 1.1, 4.5], yaw: 0.0, levels: 3}
  - {kind: column, center: [9.5, 4.5], size: [0.5, 0.5], height: 6.0}
  - {kind: column, center: [9.5, -4.5], size: [0.5, 0.5], height: 6.0}
  - {kind: box, center: [-9.5, 7.5], size: [1.2, 1.0, 1.5], yaw: 0.3}
task:
  pallet: P1
  goal: [5.0, 2.0, 0.0]
