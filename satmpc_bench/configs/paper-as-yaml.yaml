# The paper's experiment (configs/paper.yaml) with its system stated in YAML instead of
# by name: eq. (12), the explicit-Euler map, in the expression language. It gives
# results identical to the registered chen_allgower system (tests/test_systems.py).
base: paper
name: paper-as-yaml
system:
  name: chen_allgower_yaml
  states: [x1, x2]
  inputs: [u]
  map:
    x1: "x1 + h * x2 + h * (mu + (1.0 - mu) * x1) * u"
    x2: "x2 + h * x1 + h * (mu - 4.0 * (1.0 - mu) * x2) * u"
