"""control: the flight controller process (PID and target table from the thesis). Arrives with its issue."""
