# The baseline setup of the paper's experiment (configs/paper.yaml): IPOPT for every NLP
# from cold starts, plain rejection sampling (a draw is feasible when IPOPT solves its OCP).
base: paper
name: paper-baseline
solver:
  preset: baseline
  feasibility: null        # the paper's fast choices, removed: the preset sets them
  first: null
  closed_loop: null
