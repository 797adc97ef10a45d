# State that agent i publishes to its neighbours once per control tick.
# Neighbours use only position_estimate and psi; the other fields are for analysis and viewers.

std_msgs/Header header          # stamp: time of the tick; frame_id: common frame (world)
uint32 agent_id
uint32 tick                     # control tick k the values belong to (0 = first pose)

geometry_msgs/Point position_estimate   # p_hat_i(k): own intermediate point in the common frame [m]
float64 psi                             # psi_i(k) = wrap(body heading - intermediate heading) [rad]

geometry_msgs/Point intermediate_point  # r_i(k): virtual holonomic point in the body frame [m]
geometry_msgs/Point held_target         # s_i(k-1): held virtual desired point in the body frame [m]
