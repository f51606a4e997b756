"""Command-line interface: `dexdrake <command>`; one module per command."""
