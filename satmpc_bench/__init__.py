"""satmpc-bench: a reproducible Monte-Carlo benchmark of saturation-reuse NMPC."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("satmpc-bench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
