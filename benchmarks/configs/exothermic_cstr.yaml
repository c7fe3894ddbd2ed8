# An exothermic CSTR (first-order A -> B, Arrhenius rate, cooling jacket), held at its
# open-loop unstable steady state, as a new user writes it: no solver block. Parameters
# and the steady state (c = 0.5 mol/l, T = 350 K at Tc = 300 K) are the classic
# exothermic CSTR of D. E. Seborg, T. F. Edgar, D. A. Mellichamp, Process Dynamics and
# Control (Wiley), widely reused (tests/data/exothermic.yaml is the same model). Stiff
# (k0 = 7.2e10, E/R = 8750 K): the fast setup and the baseline have disagreed on it. `satmpc-bench bench benchmarks/configs/exothermic_cstr.yaml --samples
# 200`: docs/performance.md.
name: exothermic_cstr
system:
  name: exothermic
  states: [c, T]
  inputs: [Tc]
  params: {q: 100.0, V: 100.0, cf: 1.0, Tf: 350.0, k0: 7.2e10, ER: 8750.0, dH: 5.0e4, rho: 1000.0, Cp: 0.239, UA: 5.0e4}
  ode:
    c: "q / V * (cf - c) - k0 * exp(-ER / T) * c"
    T: "q / V * (Tf - T) + dH / (rho * Cp) * k0 * exp(-ER / T) * c + UA / (V * rho * Cp) * (Tc - T)"
  discretization: {method: rk4, h: 0.05}
  operating_point: {x: [0.5, 350.0], u: [300.0]}
constraints:
  x_min: [0.0, 320.0]
  x_max: [1.0, 380.0]
  u_min: [280.0]
  u_max: [320.0]
cost:
  Q: [[10.0, 0.0], [0.0, 0.01]]
  R: 0.001
  terminal: {method: auto}
horizon: 15
sampling:
  n_samples: 200
disturbance:
  bound: [0.001, 0.1]
