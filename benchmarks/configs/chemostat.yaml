# A chemostat with substrate inhibition (Haldane kinetics), held at its open-loop
# unstable steady state, as a new user writes it: no solver block. Parameters and the
# steady states are B. W. Bequette's bioreactor example (Process Control: Modeling,
# Design and Simulation, Prentice Hall 2003, section 16.5): mu_max 0.53 1/h,
# k_m 0.12 g/l, k_1 0.4545 l/g, Y 0.4, S_f 4 g/l, D 0.3 1/h; at that dilution rate the
# steady states are washout (0, 4), a stable one (1.5301, 0.1746) and the unstable
# (0.9951, 1.5122) regulated here. `satmpc-bench bench benchmarks/configs/chemostat.yaml
# --samples 400`: docs/performance.md.
name: chemostat
system:
  name: chemostat
  states: [X, S]
  inputs: [D]
  params: {mu_max: 0.53, k_m: 0.12, k_1: 0.4545, Y: 0.4, S_f: 4.0}
  ode:
    X: "(mu_max * S / (k_m + S + k_1 * S**2) - D) * X"
    S: "D * (S_f - S) - mu_max * S / (k_m + S + k_1 * S**2) * X / Y"
  discretization: {method: rk4, h: 0.5}
  operating_point: {x: [0.995103, 1.512243], u: [0.3]}
constraints:
  x_min: [0.2, 0.05]
  x_max: [1.6, 3.5]
  u_min: [0.05]
  u_max: [0.6]
cost:
  Q: [[1.0, 0.0], [0.0, 1.0]]
  R: 1.0
  terminal: {method: auto}
horizon: 15
sampling:
  n_samples: 400
disturbance:
  bound: [0.005, 0.005]
