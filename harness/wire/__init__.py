"""The wire: python-can buses opened from CLI-style options, and a codec for any DBC."""
