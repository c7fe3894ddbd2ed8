"""The result schema, defined once, and run directories: the only code that writes results."""
