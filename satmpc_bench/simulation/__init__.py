"""One closed loop from one initial state under one policy (in Python, and the same loop in
C), and the per-sample random streams both controllers share. No I/O."""
