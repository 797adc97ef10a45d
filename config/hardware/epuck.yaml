# Real e-pucks for `iocs run SCENARIO --hardware epuck` (see README, "Running on e-pucks").
# One entry per agent of the scenario. Pair each robot first, then bind it to a tty:
#   bluetoothctl  (scan on, pair <MAC>, PIN = the robot's 4-digit number for e-puck1, 0000 for e-puck2)
#   sudo rfcomm bind /dev/rfcomm0 <MAC> 1      # e-puck1: channel 1; e-puck2: channel 2
generation: epuck1        # epuck1 (1000 steps/s) or epuck2 (1100 steps/s)
command_rate: 20          # Hz per robot: one round trip in flight, Bluetooth sustains about 10-20
watchdog: 0.25            # s: a robot whose commands stop is stopped within this
robots:
  - {agent: 0, device: /dev/rfcomm0, mac: "10:00:E8:00:00:00"}
  - {agent: 1, device: /dev/rfcomm1, mac: "10:00:E8:00:00:01"}
  - {agent: 2, device: /dev/rfcomm2, mac: "10:00:E8:00:00:02"}
  - {agent: 3, device: /dev/rfcomm3, mac: "10:00:E8:00:00:03"}
