"""The emulator's CAN face: the plant as the machine's CANopen devices (CiA 408, 406, 404).

- ``valve_dsm``  the valve's side of the CiA 408 device state machine
- ``node``       one CANopen device: OD from its EDS (canopen), SDO server (canopen), NMT, heartbeat, EMCY, TPDO
- ``devices``    the three profiles: ``ValveNode``, ``PositionNode``, ``PressureNode``
- ``face``       ``CanFace``: plants + devices + faults, lockstep (SYNC advances) or real time
- ``transport``  ``SocketcandServer`` (python-can's ``socketcand`` interface connects) and ``PythonCanPort``
- ``loop``       the event loop, and ``FaceThread`` for in-process tests on python-can's ``virtual`` bus
- ``harness``    ``InProcessCan``: a face on a ``virtual`` bus in a thread plus ``can`` backends on it
- ``server``     the process: ``hydrotrack-emulator serve --face can ...`` (control channel, TRUTH frames, fault CLI)
"""
