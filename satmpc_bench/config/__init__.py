"""The experiment a user writes: pydantic models that refuse unknown keys, YAML reading, CLI
overrides, sweep expansion, and the problem (plain arrays) built from a validated config."""
