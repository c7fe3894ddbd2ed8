# The paper's system (eq. 12) with terminal ingredients computed by the
# quasi-infinite-horizon recipe instead of typed in: LQR gain, kappa = 2.506 (the value
# whose P comes closest to the paper's P, see docs/systems.md, Terminal sets), alpha from the conditions.
name: chen_allgower
system:
  name: chen_allgower
  params: {h: 0.1, mu: 0.5}
constraints:
  x_min: [-2.0, -2.0]
  x_max: [2.0, 2.0]
  u_min: [-0.5]
  u_max: [0.5]
cost:
  Q: [[0.05, 0.0], [0.0, 0.05]]
  R: 0.1
  terminal: {method: auto, kappa: 2.506}
horizon: 12
sampling: {n_samples: 2000, seed: 20190612, max_draws: 100000}
disturbance: {enabled: true, bound: [0.01, 0.01], samples: saturated}
closed_loop: {max_steps: 200, state_tol: 1.0e-6, reuse_rule: first}
saturation: {tol: 1.0e-6}
solver:
  reference: {tol: 1.0e-10, max_iter: 200}
  feasibility: {method: sqp, max_iter: 15, tol: 1.0e-8, grid: 61}
  first: sqp
  closed_loop: sqp
  sqp: {tol: 1.0e-10, max_iter: 50}
parallel: {jobs: 2, chunk_size: 100}
