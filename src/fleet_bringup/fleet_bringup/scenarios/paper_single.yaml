# Section III-B: one quadrotor, Table 1 gains, z unit step at t = 1 s,
# x = y = sin(0.086 pi t) from t = 10 s, yaw 0, angle perturbation from t = 23 s (Eq. 46).
name: paper_single
description: Single-vehicle FSMC + PD experiment of Section III-B (Figures 4-7)
duration: 50.0
sample_time: 0.0005       # 0.5 ms: h k / eps = 1 for k_z = k_psi = 10, eps = 0.005, below the sampled
                          # boundary layer's bound 2; at 1 ms (= 2) u1 chatters (docs/reproducing-the-paper.md)
# planner_period defaults to sample_time: the reference is sampled every control tick
vehicle_model:
  mass: 1.4
  inertia: [0.02, 0.02, 0.04]
controller:
  fsmc: {lambda_z: 7, lambda_phi: 1, lambda_theta: 1, lambda_psi: 7,
         rho_z: 1, rho_phi: 1, rho_theta: 1, rho_psi: 1,
         k_z: 10, k_phi: 1.5, k_theta: 1.5, k_psi: 10, alpha: 0.5, eps: 0.005}
  pd: {kp_x: 30, kd_x: 5, kp_y: 30, kd_y: 5}
  reference_bandwidth: [3.0, 3.0, 3.0, 3.0]
vehicles:
  - name: uav0
    role: leader
    initial_position: [0, 0, 0]
    perturbation:
      phi: {offset: 0.1, amplitude: 0.01, period: 1.8, start: 23}
      theta: {offset: 0.1, amplitude: 0.01, period: 1.8, start: 23}
      psi: {offset: 0.1, amplitude: 0.01, period: 1.8, start: 23}
mission:
  waypoints:
    - {time: 0, position: [0, 0, 0]}
    - {time: 1, position: [0, 0, 1]}
  sines:
    - {axis: x, amplitude: 1.0, omega: 0.27017696820872216, start: 10}   # 0.086 pi
    - {axis: y, amplitude: 1.0, omega: 0.27017696820872216, start: 10}
