"""The package version (read by pyproject.toml, the CLI's --version and the batch manifest)."""

__version__ = "0.4.0"
