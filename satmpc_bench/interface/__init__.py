"""The user's entry points: the Typer commands and the notebook API. They parse, call one
library function and turn expected user errors into one line and an exit code; no numerics."""
