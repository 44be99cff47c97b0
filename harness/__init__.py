"""HIL bench harness: runner, recorder and scoring for PMSM speed controllers over CAN."""
