"""twiplab: host-side toolkit for a two-wheeled inverted pendulum (TWIP) balanced by regular-form SMC."""

from typing import Any

from twiplab import _compiled

_compiled.install()  # the compiled tick modules, where pip install built them (twiplab/_compiled.py)


def __getattr__(name: str) -> Any:
    """``__version__``, looked up on first use: importlib.metadata costs tens of ms at every start-up."""
    if name != "__version__":
        raise AttributeError(f"module 'twiplab' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        value = version("twiplab")  # one place: pyproject.toml's [project] version
    except PackageNotFoundError:  # a source tree that was never installed
        value = "0+unknown"
    globals()["__version__"] = value
    return value
