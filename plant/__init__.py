"""Plant emulator: power stage + PMSM + the drive's internal current loop.

The speed loop is what the bench puts under test; everything below the torque
reference lives here (Espina et al., Fig. 1 without the speed PI).
"""
