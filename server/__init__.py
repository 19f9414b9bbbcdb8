"""The autorl study service: a SQL study store, a REST API and GP-bandit suggestions."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("autorl")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"
