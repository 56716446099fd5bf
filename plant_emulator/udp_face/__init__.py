"""The emulator's UDP face: the plant behind one UDP port speaking ``hal.wire`` (the ``emulator`` backend).

- ``server``  the process: ``hydrotrack-emulator [serve] ...`` (real time or lockstep, valve watchdog,
              TRUTH frames, the control channel through ``plant_emulator.control_commands``)

Beside it, ``plant_emulator/can_face/`` is the same physics as the machine's CANopen devices.
"""
