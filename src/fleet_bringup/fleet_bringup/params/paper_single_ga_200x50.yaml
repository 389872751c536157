# fleet tune paper_single --population 200 --generations 50 --seed 0 --workers 2 (the paper's GA
# configuration, 13 genes within the paper's bounds); measured here: 10 000 evaluations, 673 s on 2 cores.
controller:
  fsmc:
    rho_z: 9.75687820364438
    rho_phi: 9.971485239982622
    rho_theta: 8.997078098853573
    rho_psi: 9.818663212454032
    lambda_z: 9.736102524944824
    lambda_phi: 9.793736936350825
    lambda_theta: 9.920591138530142
    lambda_psi: 8.704835766483946
    alpha: 0.050973349502810246
    k_z: 2.0
    k_phi: 5.0
    k_theta: 5.0
    k_psi: 10.0
  pd:
    kp_x: 97.66824831223676
    kd_x: 19.28048064507906
    kp_y: 99.2056814185658
    kd_y: 22.202201744821604
meta:
  scenario: paper_single
  optimizer: ga
  best_iae: 0.003878399644692903
  evaluations: 10000
  wall_time_s: 672.7987682419989
  population: 200
  generations: 50
  seed: 0
  sample_time: 0.001
  bounds:
    rho_z:
    - 1.0
    - 10.0
    rho_phi:
    - 1.0
    - 10.0
    rho_theta:
    - 1.0
    - 10.0
    rho_psi:
    - 1.0
    - 10.0
    lambda_z:
    - 1.0
    - 10.0
    lambda_phi:
    - 1.0
    - 10.0
    lambda_theta:
    - 1.0
    - 10.0
    lambda_psi:
    - 1.0
    - 10.0
    alpha:
    - 0.01
    - 0.9
    kp_x:
    - 1.0
    - 100.0
    kd_x:
    - 1.0
    - 100.0
    kp_y:
    - 1.0
    - 100.0
    kd_y:
    - 1.0
    - 100.0
