# Table 1 of the paper [1/s]: orientation alignment, position estimate, holonomic velocity,
# unicycle forward speed and turn rate.
k_theta: 5.0
k_p_hat: 5.0
k_p: 4.0
k_v: 4.0
k_omega: 25.0
