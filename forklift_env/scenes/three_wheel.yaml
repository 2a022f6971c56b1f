# The thesis's layout (fig. 5.23) served by the 1.5 t three-wheel truck (cb1500-3w): a
# 1.16 m wheelbase and a 1.0 m turning radius of the front-axle centre, 1000 mm forks.
name: three_wheel
bounds: [-12.0, -12.0, 12.0, 12.0]
resolution: 0.1
forklift:
  pose: [-8.0, -8.0, 1.5708]
  model: cb1500-3w                # min_turn_radius: the model's own
pallets:
  - {id: M1, pose: [-2.95, 0.0, 1.5708], movable: true}
  - {id: B3, pose: [-2.95, 1.35, 1.5708], movable: false}
  - {id: B4, pose: [3.0, 7.5, 0.0], movable: false}
  - {id: B5, pose: [-7.5, 7.0, 0.0], movable: false}
obstacles:
  - {kind: wall, start: [9.0, -9.0], end: [9.0, 9.0], thickness: 0.2, height: 3.0}
  - {kind: column, center: [2.5, -5.0], size: [0.6, 0.6], height: 4.0}
  - {kind: column, center: [-0.5, 5.5], size: [0.6, 0.6], height: 4.0}
task:
  pallet: M1
  goal: [6.0, 2.5, 1.5708]
  tolerance: {position: 0.10, yaw: 0.0873}
