"""From a finished run to numbers and pictures: statistics, the paper's published values,
the report and its renderers (text, markdown, LaTeX, CSV, JSON, HTML), sweeps, comparisons
and figures. Pure functions of DataFrames, but for reading a run through storage."""
