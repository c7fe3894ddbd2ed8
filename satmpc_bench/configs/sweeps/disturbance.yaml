# Sweep: the disturbance bound 0..0.05 (both states): removed trajectories and saving.
base: paper
sweep:
  combine: grid
  axes:
    disturbance.bound: [[0.0, 0.0], [0.005, 0.005], [0.01, 0.01], [0.02, 0.02], [0.03, 0.03], [0.05, 0.05]]
name: disturbance
sampling:
  n_samples: 2000
