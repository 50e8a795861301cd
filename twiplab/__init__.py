"""twiplab: host-side toolkit for a two-wheeled inverted pendulum (TWIP) balanced by regular-form SMC."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("twiplab")  # one place: pyproject.toml's [project] version
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
