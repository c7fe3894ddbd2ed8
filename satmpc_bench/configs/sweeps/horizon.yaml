# Sweep: the horizon N = 4..24 on the paper's system (P, alpha as the paper's).
base: paper
sweep:
  combine: grid
  axes:
    horizon: [4, 6, 8, 10, 12, 16, 20, 24]
name: horizon
sampling:
  n_samples: 2000
