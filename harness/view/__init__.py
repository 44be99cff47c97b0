"""rerun: where a recording goes (options), what a kind shows (series), the loop's side (live) and the recorder process (recording)."""
