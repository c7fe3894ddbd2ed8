"""Running an experiment: workers that build their solvers once and simulate chunks of
samples, the driver that streams chunks into a run directory, sweeps of such runs, and the
backends (joblib's process pool on one machine, Dask on a cluster) they run on."""
