"""ArduCopter SITL on our plant: the binary and its process (`binary`), the ground station and
the flight procedure (`flight`), `hexftc ardupilot` (`driver`). docs/ardupilot.md."""
