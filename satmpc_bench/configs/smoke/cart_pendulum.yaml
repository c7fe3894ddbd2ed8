# Smoke test of configs/systems/cart_pendulum.yaml: the same study with 6 samples, in one process.
# Inverted pendulum on a cart (acados' pendulum-on-cart example): cart 1 kg, ball
# 0.1 kg, rod 0.8 m, |F| <= 80 N, RK4 with h = 0.05 s and N = 20 (1 s), weights
# 2 diag(1e3, 1e3, 1e-2, 1e-2) and 2e-2 as there. The state box is our choice (acados
# states none); draws come from a smaller box around the upright position.
name: cart_pendulum-smoke
system:
  name: cart_pendulum
  discretization: {method: rk4, h: 0.05}
constraints:
  x_min: [-2.0, -1.5, -10.0, -20.0]
  x_max: [2.0, 1.5, 10.0, 20.0]
  u_min: [-80.0]
  u_max: [80.0]
cost:
  Q: [[2000.0, 0, 0, 0], [0, 2000.0, 0, 0], [0, 0, 0.02, 0], [0, 0, 0, 0.02]]
  R: 0.02
  terminal: {method: auto, kappa: 1.1}
horizon: 20
sampling:
  n_samples: 6
  seed: 20190612
  max_draws: 100000
  box: {x_min: [-1.0, -0.8, -1.0, -2.0], x_max: [1.0, 0.8, 1.0, 2.0]}
disturbance: {enabled: true, bound: [0.001, 0.002, 0.005, 0.01], samples: saturated}
closed_loop: {max_steps: 200, state_tol: 1.0e-6, reuse_rule: first}
saturation: {tol: 1.0e-6}
solver:
  reference: {tol: 1.0e-10, max_iter: 200}
  feasibility: {method: sqp, max_iter: 15, tol: 1.0e-8, confirm: phase1}
  first: ipopt             # several local optima: classify with IPOPT's (cold start)
  closed_loop: sqp
  sqp: {tol: 1.0e-10, max_iter: 50}
parallel: {jobs: 1, chunk_size: 3}
