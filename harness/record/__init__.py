"""What a run leaves behind: its trace, its frame log and what the clock and the bus did."""
