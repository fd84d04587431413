"""Boards from RunResults: statistics (``ranking``), normalised scores and rankings (``scores``),
the pages (``pages``) and the board directory itself (``leaderboard``)."""
