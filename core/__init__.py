"""Shared infrastructure under every layer: reading files from strangers (``userinput``), writing
outputs that never replace what a command did not make (``outputs``), the pinned numeric platform
(``numerics``) and seed derivation (``seeding``). It names none of the layers that use it."""

# first: the numeric platform is pinned before numpy and torch load (core/numerics.py)
from roadmimic.core import numerics  # noqa: F401  # isort: skip
