# The paper's formation method as written (Section IV-B): the field of Eq. 50 acts on
# the followers' measured poses P_i, P_j (Eqs. 54, 67), its force is each reference's
# acceleration with Eq. 50's damping Da = -c v, with no leader feed-forward, no tracking
# integral and no safety term. Vehicles, gains and mission are paper_formation's. k_a,
# k_r, c and max_speed are a GA's best under the budget the shipped field had (20 x 10,
# genes in params/paper_formation_as_written_genes.yaml, result in
# params/paper_formation_as_written_ga_20x10.yaml); docs/formation-control.md compares it.
name: paper_formation_as_written
description: Leader + 3 followers, the paper's potential field as written (measured poses, Eq. 50 with damping)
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
  plane: 3d              # distances on P = [x, y, z, psi] (Eqs. 55, 66)
  reference: second_order  # F (Eq. 50) is the reference's acceleration, damped by Da = -c v
  field_at: measured     # Eqs. 54-67 on the measured poses
  leader_feedforward: false
  tracking_integral: 0.0
  measured_repulsion: 0.0  # the field's own repulsion is on the measured poses already
  k_a: 4.68              # 1/s^2; k_a, k_r, c, max_speed: the GA's best, rounded
  k_r: 2.56
  damping: 5.22          # c, 1/s
  max_speed: 2.82
