"""What every layer shares and that knows no config: the problem and solution types, the
reuse policies, the systems, and the error types."""
