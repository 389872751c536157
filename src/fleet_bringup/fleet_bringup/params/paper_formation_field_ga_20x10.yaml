formation:
  k_a: 8.226067272402588
  k_r: 19.90438185208882
  max_speed: 2.872359187344413
  tracking_integral: 1.0431469788922834
meta:
  scenario: paper_formation
  optimizer: ga
  best_formation_cost: 15.985826395644631
  evaluations: 200
  wall_time_s: 358.5907423460012
  population: 20
  generations: 10
  seed: 0
  sample_time: 0.002
  duration: 120.0
  bounds:
    k_a:
    - 0.5
    - 10.0
    k_r:
    - 0.5
    - 20.0
    max_speed:
    - 0.5
    - 3.0
    tracking_integral:
    - 0.2
    - 5.0
