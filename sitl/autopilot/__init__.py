"""The plant process (`hexftc plant`): the "autopilot + physics" role of the pair.

- `node`       the process: sockets, lockstep / real-time loops, sensor datagrams, routing
               between the companion and the ground stations, statistics, outputs;
- `services`   what the vehicle answers a ground station itself: PARAM protocol and commands;
- `telemetry`  HEARTBEAT and the ground-station telemetry streams.
"""
