"""HIL bench harness: the loop mechanism, the kinds of loop, the wire, the records, the views and the scores
of motor-drive controllers over CAN."""

__version__ = "0.1.0"  # the distribution's version too (pyproject.toml reads it from here)
