"""Measurements beside the board: speed (``perf``), the peer library (``peer_imitation``, run by
the peer's own Python), scenario learnability (``learnability``) and previews (``preview``)."""
