# Sweep: the reference solver's tolerance (the classification's IPOPT).
base: paper
sweep:
  combine: grid
  axes:
    solver.reference.tol: [1.0e-10, 1.0e-8, 1.0e-6]
name: reference-tol
sampling:
  n_samples: 2000
