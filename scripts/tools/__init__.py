"""The Python of the repository's scripts (``scripts/``): tools beside the product, not part of
it (not installed with roadmimic). Each module runs as a file: ``scripts/validity-probes`` runs
``validity_probes.py``; ``peer_imitation.py`` is run by the peer library's own environment
(``roadmimic perf peer``, ``scripts/peer-imitation``) and imports nothing of roadmimic."""
