# The getting-started page's own-model config, as printed there (tests/test_docs.py keeps
# the two the same): `make bench-first-run` times a new user's first runs of it.
system:
  name: pendulum
  states: [theta, omega]              # angle from hanging down (rad), speed (rad/s)
  inputs: [tau]                       # torque (N m)
  params: {g: 9.81, l: 1.0, m: 1.0, b: 0.2}
  ode:                                # d/dt of each state; ** is a power
    theta: "omega"
    omega: "-g / l * sin(theta) - b * omega / (m * l**2) + tau / (m * l**2)"
  discretization: {method: rk4, h: 0.1}
  operating_point: {x: [0, 0], u: [0]}  # the equilibrium the controller steers to
constraints:
  x_min: [-3, -6]
  x_max: [3, 6]
  u_min: [-2]
  u_max: [2]
cost: {Q: 1.0, R: 0.1}                # x'Qx + u'Ru; a scalar is that times the identity
horizon: 15
sampling: {n_samples: 200}
