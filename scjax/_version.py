"""The package version (one place: scjax.__version__ and the code fingerprint read it)."""

__version__ = "0.1.0"
