"""``python -m stitcher`` — same as the ``stitcher`` command."""

import sys

from .cli import main

sys.exit(main())
