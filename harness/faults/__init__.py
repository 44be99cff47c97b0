"""Fault injection: the scenario's ``[[faults]]`` (:mod:`.spec`), the layer between the bus and the bench's
node that applies the frame and sensor faults (:mod:`.layer`), the schedule of the plant faults each kind's
plant side applies (:mod:`.plant`), and the record of every injection and of what was detected
(:mod:`.record`)."""
