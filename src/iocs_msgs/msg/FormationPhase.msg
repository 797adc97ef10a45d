# One phase of a formation goal: from tick start_tick on, agent i drives to desired[i].
uint32 start_tick
geometry_msgs/Point[] desired   # desired positions in the world frame [m], index = agent id
