"""crankfish host SDK: `connect(url)` to a real or simulated fish, the protocol codecs, the `crankfish` CLI."""

from host_sdk.client import (  # noqa: F401 - the public API
    CommandRejectedError,
    Fish,
    FishAuthError,
    FishError,
    FishTimeoutError,
    SpecMismatchError,
    connect,
    load_key,
)

__version__ = "0.1.0"
