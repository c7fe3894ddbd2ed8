# A 3-state, 2-input system (the oscillator driving a third state), no solver block.
# `satmpc-bench bench benchmarks/configs/three_state.yaml --samples 200`: docs/performance.md.
name: three
system:
  name: three
  states: [x1, x2, x3]
  inputs: [u1, u2]
  params: {mu: 0.5}
  ode:
    x1: "x2"
    x2: "-x1 + mu * (1 - x1**2) * x2 + u1"
    x3: "-0.5 * x3 + x1 * x2 + u2"
  discretization: {method: rk4, h: 0.1}
  operating_point: {x: [0.0, 0.0, 0.0], u: [0.0, 0.0]}
constraints:
  x_min: [-2.0, -2.0, -2.0]
  x_max: [2.0, 2.0, 2.0]
  u_min: [-1.0, -1.0]
  u_max: [1.0, 1.0]
cost:
  Q: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
  R: [[0.1, 0.0], [0.0, 0.1]]
  terminal: {method: auto}
horizon: 15
sampling:
  n_samples: 200
disturbance:
  bound: [0.01, 0.01, 0.01]
