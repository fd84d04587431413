"""``python -m roadmimic.bench.cli``: the same as ``roadmimic``."""

import sys

from roadmimic.bench.cli import main

sys.exit(main())
