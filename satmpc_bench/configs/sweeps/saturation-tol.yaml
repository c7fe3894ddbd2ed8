# Sweep: does the saturation tolerance (1e-8..1e-3) bring the paper's lower-bound
# numbers (cost +2.39 %, saving 17.03 %) inside our intervals?
base: paper
sweep:
  combine: grid
  axes:
    saturation.tol: [1.0e-8, 1.0e-7, 1.0e-6, 1.0e-5, 1.0e-4, 1.0e-3]
name: saturation-tol
sampling:
  n_samples: 2000
