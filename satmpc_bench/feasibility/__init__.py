"""Deciding whether an initial state is feasible (the OCP has a solution): reachability bounds,
a quick SQP test in C, a phase-1 NLP, and a lattice that answers most draws without a solve."""
