# first: the numeric platform is pinned before numpy and torch load (envs/numerics.py)
from roadmimic.envs import numerics  # noqa: F401
