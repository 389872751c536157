# An extension of Section IV-C: leader + 6 followers on a hexagon, R = 1.5 m, n = 6,
# d = 2 R sin(pi / 6) = R = 1.5 m (Eq. 47), with the paper formation's Table 2 gains,
# mission and 2 ms sample time. The field is level (plane: horizontal): on the paper's
# 4-D distance six points at R spread out in 3-D instead of forming a ring.
name: formation_6
description: Leader + 6 followers on a hexagon (R = d = 1.5 m by Eq. 47), same mission and gains; level field (plane horizontal, an extension)
duration: 120.0
sample_time: 0.002
planner_period: 0.02
controller: &table2
  fsmc: {lambda_z: 1.0, lambda_phi: 1.6, lambda_theta: 3.8, lambda_psi: 7.0,
         rho_z: 0.012, rho_phi: 0.14, rho_theta: 0.11, rho_psi: 0.84,
         k_z: 2, k_phi: 5, k_theta: 5, k_psi: 10, alpha: 0.0124, eps: 0.005}
  pd: {kp_x: 44.3, kd_x: 38.2, kp_y: 85.9, kd_y: 15.5}
  reference_bandwidth: [3.0, 3.0, 3.0, 3.0]
vehicles:
  - {name: uav0, role: leader, initial_position: [-1, 0, 0]}
  - {name: uav1, role: follower, initial_position: [0, 0, 0]}
  - {name: uav2, role: follower, initial_position: [1, 0, 0]}
  - {name: uav3, role: follower, initial_position: [0, 2, 0]}
  - {name: uav4, role: follower, initial_position: [2, 0, 0]}
  - {name: uav5, role: follower, initial_position: [-1, 2, 0]}
  - {name: uav6, role: follower, initial_position: [2, 2, 0]}
mission:
  waypoints:
    - {time: 0, position: [1, 1, 3]}
    - {time: 20, position: [2, 2, 3]}
    - {time: 40, position: [3, 3, 3]}
    - {time: 60, position: [4, 4, 3]}
    - {time: 80, position: [5, 5, 3]}
    - {time: 100, position: [6, 6, 3]}
formation:
  radius: 1.5            # R; d follows from Eq. 47
  sensing_range: 10.0    # D
  plane: horizontal      # extension: distances on (x, y, psi) and an altitude spring; on the
                         # paper's 4-D distance six followers spread out in 3-D (docs/formation-control.md)
  reference: gradient_flow  # the force is the reference point's velocity; the paper leaves this open
  field_at: reference     # the field acts on the reference points, not the lagging measured poses
  leader_feedforward: true  # the points move with the leader's measured displacement
  tracking_integral: 1.0  # s: removes a follower's steady tracking offset (constant disturbance)
  measured_repulsion: 0.5  # Eq. 67 on the measured positions, added to each reference (a safety term)
  measured_repulsion_reach: 0.7  # m: it never takes a reference farther than this from its vehicle
  measured_repulsion_lookahead: 0.3  # s: it sees each vehicle where its measured velocity takes it
  k_a: 4.0               # 1/s; the paper gives no k_a or k_r: from the comparison in docs/formation-control.md
  k_r: 8.0
  max_speed: 1.5
