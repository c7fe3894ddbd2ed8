# Policies side by side: configs/paper.yaml with every built-in comparator.
# Event thresholds are two steps' worth of the worst disturbance (0.02, inf-norm).
base: paper
name: policies-paper
disturbance:
  samples: all             # unlike the paper: disturbed loops for every sample
controllers:
  - reuse                                  # the paper's Algorithm 1
  - {policy: event, threshold: 0.02}
  - {policy: periodic, every: 3}
  - {policy: reuse+event, threshold: 0.02}
  - rti
