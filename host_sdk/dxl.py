"""Moved to `protocol.dxl` (the wire layer sits beside the spec it implements): `host_sdk.dxl` is that same
module, kept for one release so existing scripts keep working."""

import sys

from protocol import dxl as _module

sys.modules[__name__] = _module
