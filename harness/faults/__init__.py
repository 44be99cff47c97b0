"""Fault injection: the scenario's ``[[faults]]`` (:mod:`.spec`), the layer between the bus and the bench's
node that applies the frame and sensor faults (:mod:`.layer`), and the record of every injection and of what
was detected (:mod:`.record`). The plant faults are applied by each kind's plant side."""
