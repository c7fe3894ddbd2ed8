# A quick check of the whole pipeline on the paper's system: the paper's experiment
# (configs/paper.yaml) with 40 samples, in chunks of 5.
base: paper
name: smoke
sampling:
  n_samples: 40            # seconds to run
parallel:
  chunk_size: 5
