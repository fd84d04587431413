# first: the numeric platform is pinned before numpy and torch load (core/numerics.py)
from roadmimic.core import numerics  # noqa: F401
