# The terminal level alpha (paper: 0.0606; the recipe with the paper's P: 0.0705), 5000 samples:
# does the terminal set explain the paper's lower-bound cost change (2.39 %)?
base: paper
sweep:
  combine: grid
  axes:
    cost.alpha: [0.0606, 0.0650, 0.0705]
name: terminal-alpha
