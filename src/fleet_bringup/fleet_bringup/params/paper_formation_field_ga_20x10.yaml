formation:
  k_a: 8.700199762323923
  k_r: 19.90438185208882
  max_speed: 2.835108789890624
  tracking_integral: 1.0431469788922834
meta:
  scenario: paper_formation
  optimizer: ga
  best_formation_cost: 14.814747152311147
  evaluations: 200
  wall_time_s: 466.65638630800095
  population: 20
  generations: 10
  seed: 0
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
