# Policies side by side: configs/systems/quadruple_tank.yaml with every built-in comparator.
# Event thresholds are two steps' worth of the worst disturbance (0.1, inf-norm).
# Quadruple-tank process (Johansson 2000, minimum-phase setting P-): levels h1..h4 in
# cm, pump voltages v1, v2 in V. Johansson's operating point h = (12.4, 12.7, 1.8, 1.4)
# at v = (3, 3) is rounded; the exact equilibrium for v = (3, 3) is computed (see the
# manifest). Input bounds 2..4 V (|v - 3| <= 1 V, the Multi-Parametric Toolbox's
# fourtanksdemo); levels between 0.5 and 20 cm (our choice: keeps sqrt(h) defined).
name: policies-quadruple_tank
system:
  name: quadruple_tank
  discretization: {method: rk4, h: 5.0}   # seconds (Ts = 5 s as in fourtanksdemo)
  operating_point: {x: [12.4, 12.7, 1.8, 1.4], u: [3.0, 3.0]}
constraints:
  x_min: [0.5, 0.5, 0.5, 0.5]
  x_max: [20.0, 20.0, 20.0, 20.0]
  u_min: [2.0, 2.0]
  u_max: [4.0, 4.0]
cost:
  Q: [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
  R: [[0.1, 0.0], [0.0, 0.1]]
  terminal: {method: auto, kappa: 1.1}
horizon: 20
sampling:
  n_samples: 2000
  seed: 20190612
  max_draws: 100000
  box: {x_min: [9.0, 9.0, 0.5, 0.5], x_max: [16.0, 16.0, 4.0, 4.0]}
disturbance: {enabled: true, bound: [0.05, 0.05, 0.05, 0.05], samples: all}   # disturbed loops for every sample
closed_loop: {max_steps: 300, state_tol: 1.0e-6, reuse_rule: first}
saturation: {tol: 1.0e-6}
solver:
  reference: {tol: 1.0e-10, max_iter: 200}
  feasibility: {method: sqp, max_iter: 15, tol: 1.0e-8, confirm: phase1}
  first: sqp
  closed_loop: sqp
  sqp: {tol: 1.0e-10, max_iter: 50}
parallel: {jobs: 2, chunk_size: 50}
controllers:
  - reuse                                  # the paper's Algorithm 1
  - {policy: event, threshold: 0.1}
  - {policy: periodic, every: 3}
  - {policy: reuse+event, threshold: 0.1}
  - rti
