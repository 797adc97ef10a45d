# Scenario C of the paper (Figs 20-21): 4 agents on a circle of radius 120 px around (320, 240).
name: circle_4
description: 4 agents equally spaced on a circle, radius 120 px.
agents: 4
phases:
  - start_tick: 0
    desired: [[320, 360], [200, 240], [320, 120], [440, 240]]
units: px                      # lengths in pixels of the paper's 640x480 camera plane
metres_per_pixel: 0.0025       # 640 px = 1.6 m: the one pixel -> metre scale
arena: {width: 640, height: 480, enforce_bounds: false}
graph: two_predecessor         # agent 1 observes 0; agent i >= 2 observes i-1 and i-2 (method.md 5)
desired_heading: 0.0           # the common frame is the world frame (leader heading 0)
gains: ../gains/table1.yaml
robot: ../robots/epuck.yaml
control:
  dt: 0.02                     # s
  update_step: 1.0             # lambda, px
  iocs: true
  strategy: ncs                # ncs (the paper) or nid (near-identity baseline)
  reference: faithful          # faithful or clipped eq. 21
  dead_zone: 1.0e-6            # px
  nid_offset: 10.0             # px
  estimate_init: own_position
  saturate_commands: false     # the paper's simulations have no wheel limits
initial:
  seed: 1
  x_range: [20, 620]
  y_range: [20, 460]
  leader_heading: 0.0
run:
  mode: lockstep
  max_ticks: 3000
  convergence_box: 6.0
  wall_timeout: 600.0
  command_timeout: 0.25
  sim_saturation: false
