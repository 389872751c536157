formation:
  k_a: 4.683582969799948
  k_r: 2.557157951619476
  damping: 5.218311136547819
  max_speed: 2.8178863826696685
meta:
  scenario: paper_formation_as_written
  optimizer: ga
  best_formation_cost: 94.06324984925226
  evaluations: 200
  wall_time_s: 255.57936147800137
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
    damping:
    - 0.5
    - 8.0
    max_speed:
    - 0.5
    - 3.0
