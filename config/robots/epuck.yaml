# GCtronic e-puck (1.x and 2): SI units. 1000 steps/s at most, 1000 steps per wheel revolution,
# wheel diameter 41 mm -> 0.1288 m/s per wheel; distance between the wheels 53 mm.
name: epuck
axle_length: 0.053
wheel_diameter: 0.041
steps_per_revolution: 1000
max_steps_per_second: 1000
max_wheel_speed: 0.1288
body_radius: 0.037      # m: the body is 74 mm across (collisions in the simulator, marker size)
