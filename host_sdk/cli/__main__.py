"""`python -m host_sdk.cli`."""

import sys

from host_sdk.cli import main

sys.exit(main())
