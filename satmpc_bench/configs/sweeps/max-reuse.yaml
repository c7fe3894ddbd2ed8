# Sweep: how many saturated inputs should be applied open loop? max_reuse
# caps the open-loop run (1..12); 12 is the paper's Algorithm 1 at N = 12.
base: paper
sweep:
  combine: grid
  axes:
    closed_loop.max_reuse: [1, 2, 4, 8, 12]
name: max-reuse
sampling:
  n_samples: 2000
