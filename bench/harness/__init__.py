"""Measurements beside the board: speed and the peer library (``perf``; the peer's side is the
repository's scripts/tools/peer_imitation.py, run by the peer's own Python), scenario
learnability (``learnability``) and previews (``preview``)."""
