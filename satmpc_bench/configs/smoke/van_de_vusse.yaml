# Smoke test of configs/systems/van_de_vusse.yaml: the same study with 6 samples, in one process.
# Van de Vusse CSTR (do-mpc's CSTR example after Klatt & Engell 1998): c_A, c_B in
# mol/L, T_R, T_K in deg C, inputs F in 1/h and Q_dot in kJ/h with do-mpc's bounds
# 5 <= F <= 100, -8500 <= Q_dot <= 0, RK4 with do-mpc's t_step = 0.005 h, N = 20. The
# steady inputs F = 18, Q_dot = -4500 are our choice; the exact equilibrium is computed.
# Weights: states and inputs scaled as in do-mpc (T by 100, F by 100, Q_dot by 2000),
# inputs weighted 0.01 (our choice).
name: van_de_vusse-smoke
system:
  name: van_de_vusse
  discretization: {method: rk4, h: 0.005}
  operating_point: {x: [1.214, 0.891, 133.8, 128.6], u: [18.0, -4500.0]}
constraints:
  x_min: [0.1, 0.1, 50.0, 50.0]
  x_max: [2.0, 2.0, 140.0, 140.0]
  u_min: [5.0, -8500.0]
  u_max: [100.0, 0.0]
cost:
  Q: [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0e-4, 0], [0, 0, 0, 1.0e-4]]
  R: [[1.0e-6, 0.0], [0.0, 2.5e-9]]
  terminal: {method: auto, kappa: 1.1}
horizon: 20
sampling:
  n_samples: 6
  seed: 20190612
  max_draws: 100000
  box: {x_min: [0.5, 0.5, 110.0, 110.0], x_max: [1.9, 1.3, 139.0, 139.0]}
disturbance: {enabled: true, bound: [0.01, 0.01, 0.1, 0.1], samples: saturated}
closed_loop: {max_steps: 300, state_tol: 1.0e-6, reuse_rule: first}
saturation: {tol: 1.0e-6}
solver:
  reference: {tol: 1.0e-10, max_iter: 200}
  feasibility: {method: sqp, max_iter: 15, tol: 1.0e-8, confirm: phase1}
  first: sqp
  closed_loop: sqp
  sqp: {tol: 1.0e-10, max_iter: 50}
parallel: {jobs: 1, chunk_size: 3}
