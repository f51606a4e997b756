"""Scenario YAML files for `dexdrake run`; every one is smoke-tested."""
