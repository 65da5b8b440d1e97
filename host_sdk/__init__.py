"""crankfish host SDK: `connect(url)` to a real or simulated fish, the protocol codecs, the `crankfish` CLI."""

from host_sdk.client import (  # noqa: F401 - the public API
    CommandRejectedError,
    Fish,
    FishError,
    FishTimeoutError,
    SpecMismatchError,
    connect,
)

__version__ = "0.1.0"
