# Sweep: Algorithm 1 after the first NLP only (the paper) or after every NLP; both points
# share one pass (samples, first NLPs, classic loops computed once).
base: paper
sweep:
  combine: grid
  axes:
    closed_loop.reuse_rule: [first, every]
name: reuse-rule
sampling:
  n_samples: 2000
