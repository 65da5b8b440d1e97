"""Moved to `protocol.framing` (the wire layer sits beside the spec it implements): `host_sdk.framing` is that same
module, kept for one release so existing scripts keep working."""

import sys

from protocol import framing as _module

sys.modules[__name__] = _module
