"""``python -m satmpc_bench``."""

from satmpc_bench.interface.cli import main

main()
