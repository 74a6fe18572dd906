"""The plant process (`hexftc plant`): the "autopilot + physics" role of the pair.

- `node`       the process: sockets, lockstep / real-time loops, sensor datagrams, routing
               between the companion and the ground stations, statistics, outputs;
- `commands`   COMMAND_LONG / COMMAND_INT the vehicle answers itself (arming, takeoff, land,
               RTL, reposition, home, intervals, failure injection, ...);
- `params`     the plant's PARAM protocol (SIM_*, MIS_*, ...);
- `mission`    the MAVLink mission protocol (upload, download, clear, set current);
- `ftp`        MAVLink FTP: `@PARAM/param.pck` (ArduPilot's packed parameters), NAKs for the rest;
- `navigator`  arming, modes, takeoff / land / RTL / mission legs: the target it sends to the
               companion (the only controller);
- `modes`      the standard mode microservice and the PX4 custom-mode encoding;
- `failsafe`   supervision of the companion link and the plant's fallback landing;
- `telemetry`  HEARTBEAT and the ground-station telemetry streams.
"""
