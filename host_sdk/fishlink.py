"""Moved to `protocol.fishlink` (the wire layer sits beside the spec it implements): `host_sdk.fishlink` is that same
module, kept for one release so existing scripts keep working."""

import sys

from protocol import fishlink as _module

sys.modules[__name__] = _module
