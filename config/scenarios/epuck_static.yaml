# Scenario A on e-pucks (emulated or real): wheel saturation, the safety stage (bodies apart and
# inside the arena) and the turn-in-place reference generator, free-running at 50 Hz. Run: iocs run epuck_static --hardware emulated
name: epuck_static
description: Paper scenario A on e-pucks - wheel limits, the safety stage, turn-in-place reference.
agents: 4
phases:
  - start_tick: 0
    desired: [[320, 360], [200, 240], [320, 120], [440, 240]]
units: px
metres_per_pixel: 0.0025
arena: {width: 640, height: 480, enforce_bounds: false}
graph: two_predecessor
desired_heading: 0.0
gains: ../gains/table1.yaml
robot: ../robots/epuck.yaml
control:
  dt: 0.02
  update_step: 1.0
  iocs: true
  strategy: ncs
  reference: turn_in_place       # not the paper's eq. 21: turns on the spot for a target behind (docs/safety.md)
  dead_zone: 0.6                # px (1.5 mm): a parked robot stands still instead of turning on camera noise (docs/safety.md)
  nid_offset: 10.0
  estimate_init: own_position
  saturate_commands: true       # the agents command what the wheels can do
  safety: barrier               # bodies apart and inside the arena (docs/safety.md)
initial:
  seed: 1
  x_range: [20, 620]
  y_range: [20, 460]
  leader_heading: 0.0
run:
  mode: free
  max_ticks: 6000
  convergence_box: 6.0
  wall_timeout: 300.0
  command_timeout: 0.25
  sim_saturation: true
  sim_collisions: true          # 37 mm bodies push each other apart in the simulator
