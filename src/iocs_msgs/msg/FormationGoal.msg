# The formation goal of a run: the interaction graph and the desired positions over time.
# Published once, latched (transient local).

std_msgs/Header header          # stamp: time of tick 0; frame_id: world
float64 dt                      # control period [s]
uint32 num_agents
uint32[] edge_observer          # edge e: agent edge_observer[e] observes agent edge_observed[e]
uint32[] edge_observed
float64 desired_heading         # orientation of the common frame in the world frame [rad]
FormationPhase[] phases         # sorted by start_tick; phases[0].start_tick == 0
