# One step of a vehicle's FSMC + PD controller (<ns>/controller_state), sent with the
# command of the same tick. Field order is fsmc_controller.law.CONTROLLER_STATE_MESSAGE_FIELDS.
# header.stamp: the tick (the odometry's stamp); header.frame_id: the body frame, <ns>/base_link.
# When the step did not run the law (no valid odometry or reference) every value up to
# safe_mode is NaN and safe_mode is 1.
std_msgs/Header header

# tracking errors, measured - desired: m (x, y, z) and rad (Eqs. 14-15, 37, 41)
float64 e_x
float64 e_y
float64 e_z
float64 e_phi
float64 e_theta
float64 e_psi

# sliding surfaces s = e' + lambda D^alpha e + rho e (Eq. 16 for z, Eq. 40 for the angles)
float64 s_z
float64 s_phi
float64 s_theta
float64 s_psi

# filtered references: m, rad; phi_d and theta_d from the PD loop (Eqs. 38-39)
float64 x_d
float64 y_d
float64 z_d
float64 psi_d
float64 phi_d
float64 theta_d

# the law's inputs before saturation: u1 in N, u2-u4 in N m (Eqs. 32, 42-44)
float64 u1_raw
float64 u2_raw
float64 u3_raw
float64 u4_raw

# 1 where the input was clipped to its limit, else 0
float64 saturated_u1
float64 saturated_u2
float64 saturated_u3
float64 saturated_u4

# 1 when the safe command (hover thrust, zero torques) was sent instead of the law's
float64 safe_mode

# the state the step measured: m, rad, m/s, rad/s (world position, Euler angles and rates)
float64 x
float64 y
float64 z
float64 phi
float64 theta
float64 psi
float64 x_dot
float64 y_dot
float64 z_dot
float64 phi_dot
float64 theta_dot
float64 psi_dot

# the command sent on <ns>/cmd_wrench: u1 in N, u2-u4 in N m
float64 u1
float64 u2
float64 u3
float64 u4
