# The paper's experiment (Dyrska, Mitze, Moennigmann: "Accelerated Nonlinear Model
# Predictive Control by Exploiting Saturation"), Section 4.
name: paper
system:
  name: chen_allgower      # eq. (12): Chen-Allgoewer example, explicit Euler
  params: {h: 0.1, mu: 0.5}
constraints:               # -2 <= x1, x2 <= 2, -0.5 <= u <= 0.5
  x_min: [-2.0, -2.0]
  x_max: [2.0, 2.0]
  u_min: [-0.5]
  u_max: [0.5]
cost:
  Q: [[0.05, 0.0], [0.0, 0.05]]
  R: 0.1
  P: [[5.9353, 5.2774], [5.2774, 5.9353]]
  alpha: 0.0606            # terminal set T = {x : x'Px <= alpha}
horizon: 12
sampling:
  n_samples: 5000          # feasible initial states, uniform in the state box
  seed: 20190612
  max_draws: 100000        # per sample, before giving up
disturbance:
  enabled: true
  bound: [0.01, 0.01]      # w uniform in [-0.01, 0.01]^2
  samples: saturated       # as in the paper: only initial states with saturated u(0)
closed_loop:
  max_steps: 200
  state_tol: 1.0e-6
  reuse_rule: first        # Algorithm 1: reuse after the first NLP only
saturation:
  tol: 1.0e-6              # |u - bound| <= tol counts as saturated
solver:
  reference:               # IPOPT: the baseline, and the fallback of every SQP solve
    tol: 1.0e-10           # converge tightly before classifying saturation
    max_iter: 200          # feasible OCPs converge in < 30 iterations
  feasibility:             # rejection sampling: quick convex-Hessian SQP + rollout
    method: sqp
    max_iter: 15
    tol: 1.0e-8
    grid: 61               # 61 x 61 lattice, trusted where a 4 x 4 block agrees
  first: sqp               # the NLP at x0 (classification), from the certificate
  closed_loop: sqp         # later NLPs: sqpmethod + qrqp, warm-started, IPOPT fallback
  sqp:
    tol: 1.0e-10
    max_iter: 50
parallel:
  jobs: 2
  chunk_size: 100          # samples per work unit (fewer, larger chunks: less overhead)
