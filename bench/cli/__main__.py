"""``python -m roadmimic.bench.cli``: the same as ``roadmimic``."""

import sys

from roadmimic.bench.cli import main

if __name__ == "__main__":  # importing the module (pkgutil.walk_packages does) runs nothing
    sys.exit(main())
