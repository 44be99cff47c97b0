"""The shared loop mechanism, which knows no kind of loop: the plug-in interface (kind), the plant's side of
the bus (side), the two clocks (lockstep, realtime) and the controller node's state machine (node)."""
