# A dead-end aisle 2.6 m wide between two pallet racks, closed by a wall. The pallet
# stands at its end; the truck has to drive in straight, and back out carrying it.
name: dead_end_aisle
bounds: [-12.0, -6.0, 11.0, 6.0]
resolution: 0.1
forklift:
  pose: [-8.0, -3.5, 1.5708]
pallets:
  - {id: P1, pose: [9.1, 0.0, 0.0], movable: true}
obstacles:
  - {kind: rack, center: [4.0, 1.85], size: [12.0, 1.1, 4.0], yaw: 0.0, levels: 3}
  - {kind: rack, center: [4.0, -1.85], size: [12.0, 1.1, 4.0], yaw: 0.0, levels: 3}
  - {kind: wall, start: [10.1, -2.4], end: [10.1, 2.4], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-11.9, 5.9], end: [10.9, 5.9], thickness: 0.2, height: 4.0}
  - {kind: wall, start: [-11.9, -5.9], end: [10.9, -5.9], thickness: 0.2, height: 4.0}
task:
  pallet: P1
  goal: [-8.0, 3.5, 1.5708]
