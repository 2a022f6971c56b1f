# The thesis's layout (fig. 5.23) with ISO 1200 x 1000 mm block pallets (EPAL 2 class):
# the task pallet's 1000 mm sides face left and right, its 1200 mm side faces the start.
name: iso_pallets
bounds: [-12.0, -12.0, 12.0, 12.0]
resolution: 0.1
forklift:
  pose: [-8.0, -8.0, 1.5708]
  min_turn_radius: 1.71
pallets:
  - {id: M1, pose: [-2.95, 0.0, 1.5708], movable: true, type: iso1200x1000}
  - {id: B3, pose: [-2.95, 1.35, 1.5708], movable: false, type: iso1200x1000}
  - {id: B4, pose: [3.0, 7.5, 0.0], movable: false, type: iso1200x1000}
  - {id: B5, pose: [-7.5, 7.0, 0.0], movable: false, type: iso1200x1000}
obstacles:
  - {kind: wall, start: [9.0, -9.0], end: [9.0, 9.0], thickness: 0.2, height: 3.0}
  - {kind: column, center: [2.5, -5.0], size: [0.6, 0.6], height: 4.0}
  - {kind: column, center: [-0.5, 5.5], size: [0.6, 0.6], height: 4.0}
task:
  pallet: M1
  goal: [6.0, 2.5, 1.5708]
  tolerance: {position: 0.10, yaw: 0.0873}
