"""The plant as ArduPilot's physics: ArduCopter SITL's JSON backend answered by our Plant.

`frames` (ArduPilot's motor tables as data, the motor map to an airframe's rotors), `motors`
(pwm -> the plant's u_bar, the MOT_* parameters that go with it), `json_link` (the servo
datagram and the JSON state line, pure), `physics` (the lockstep UDP shell around the Plant,
`hexftc ardupilot-physics`). docs/ardupilot.md.
"""
