# The thesis's layout (fig. 5.23) with GMA 48 x 40 in stringer pallets: two-way entry,
# so the task pallet can be taken only by its open ends; the upper one faces B3, 0.13 m
# away, which leaves the lower end.
name: gma_pallets
bounds: [-12.0, -12.0, 12.0, 12.0]
resolution: 0.1
forklift:
  pose: [-8.0, -8.0, 1.5708]
  min_turn_radius: 1.71
pallets:
  - {id: M1, pose: [-2.95, 0.0, 1.5708], movable: true, type: gma48x40}
  - {id: B3, pose: [-2.95, 1.35, 1.5708], movable: false, type: gma48x40}
  - {id: B4, pose: [3.0, 7.5, 0.0], movable: false, type: gma48x40}
  - {id: B5, pose: [-7.5, 7.0, 0.0], movable: false, type: gma48x40}
obstacles:
  - {kind: wall, start: [9.0, -9.0], end: [9.0, 9.0], thickness: 0.2, height: 3.0}
  - {kind: column, center: [2.5, -5.0], size: [0.6, 0.6], height: 4.0}
  - {kind: column, center: [-0.5, 5.5], size: [0.6, 0.6], height: 4.0}
task:
  pallet: M1
  goal: [6.0, 2.5, 1.5708]
  tolerance: {position: 0.10, yaw: 0.0873}
