"""The report's output formats: a module of its own so that the command line lists them
without importing the reporting code (``--help`` answers before pandas is loaded)."""

FORMATS = ("text", "markdown", "latex", "csv", "json", "html")
