# A rack too long for one simulator body: 2,790 m with 20 levels is 2,055 boxes, more than
# the 2,048 one obstacle may have; refused naming obstacles[0].size.
bounds: [-1400, -6, 1400, 6]
resolution: 0.25
forklift: {pose: [0, -4, 0]}
pallets:
  - {id: P, pose: [10, -4, 0]}
obstacles:
  - {kind: rack, center: [0, 4], size: [2790, 1.2, 6], levels: 20}
task: {pallet: P, goal: [20, -4, 0]}
