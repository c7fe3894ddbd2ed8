# Policies side by side: configs/systems/cstr.yaml with every built-in comparator.
# Event thresholds are two steps' worth of the worst disturbance (0.01, inf-norm).
# Isothermal CSTR A -> B (Diehl, Amrit & Rawlings 2011, Sec. V): concentrations cA, cB
# in mol/L, flow Q in L/min, 0 <= Q <= 20 (the paper's bound), equilibrium (0.5, 0.5)
# at Q = 12 (exact). States are bounded by their physical range 0..1 mol/L (our choice);
# the study runs in deviation variables about the equilibrium.
name: policies-cstr
system:
  name: cstr
  discretization: {method: rk4, h: 0.1}   # minutes
  operating_point: {x: [0.5, 0.5], u: [12.0]}
constraints:
  x_min: [0.0, 0.0]
  x_max: [1.0, 1.0]
  u_min: [0.0]
  u_max: [20.0]
cost:
  Q: [[1.0, 0.0], [0.0, 1.0]]
  R: 0.001
  terminal: {method: auto, kappa: 1.1}
horizon: 12
sampling: {n_samples: 2000, seed: 20190612, max_draws: 100000}
disturbance: {enabled: true, bound: [0.005, 0.005], samples: all}   # disturbed loops for every sample
closed_loop: {max_steps: 200, state_tol: 1.0e-6, reuse_rule: first}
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
  - {policy: event, threshold: 0.01}
  - {policy: periodic, every: 3}
  - {policy: reuse+event, threshold: 0.01}
  - rti
