genes:
  k_a: [0.5, 10.0]
  k_r: [0.5, 20.0]
  damping: [0.5, 8.0]
  max_speed: [0.5, 3.0]
