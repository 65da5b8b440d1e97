"""crankfish host SDK: protocol codecs, the `crankfish` CLI and (later) the Fish client."""

__version__ = "0.1.0"
