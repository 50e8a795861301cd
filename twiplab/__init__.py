"""twiplab: host-side toolkit for a two-wheeled inverted pendulum (TWIP) balanced by regular-form SMC."""

__version__ = "0.1.0"
