"""``python -m isojax.cli``: the same as ``isojax``."""

import sys

from .main import main

sys.exit(main())
