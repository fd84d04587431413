"""Scoring one policy: its rollouts on a scenario's splits (``evaluation``) and the figures measured
on them (``metrics``). The lowest room of the benchmark: it imports no other."""
