# A textbook 2-state oscillator (van der Pol, mu = 0.5) as a new user writes it: no solver
# block, so the defaults run. `satmpc-bench bench benchmarks/configs/oscillator.yaml
# --samples 400` gives the figure in docs/performance.md ("Fast by default").
name: oscillator
system:
  name: oscillator
  states: [x1, x2]
  inputs: [u]
  params: {mu: 0.5}
  ode:
    x1: "x2"
    x2: "-x1 + mu * (1 - x1**2) * x2 + u"
  discretization: {method: rk4, h: 0.1}
  operating_point: {x: [0.0, 0.0], u: [0.0]}
constraints:
  x_min: [-2.0, -2.0]
  x_max: [2.0, 2.0]
  u_min: [-1.0]
  u_max: [1.0]
cost:
  Q: [[1.0, 0.0], [0.0, 1.0]]
  R: 0.1
  terminal: {method: auto}
horizon: 15
sampling:
  n_samples: 400
disturbance:
  bound: [0.01, 0.01]
