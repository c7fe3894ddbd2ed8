"""``python -m satmpc_bench``."""

from .cli import main

main()
