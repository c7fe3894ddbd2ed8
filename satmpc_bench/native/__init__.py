"""Generated and hand-written C: the compile, the per-machine cache of shared libraries, and
the remembered self-checks that compiled code agrees with CasADi's library solvers."""
