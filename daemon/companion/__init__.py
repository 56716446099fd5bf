"""The companion process: the network face of ``hydrotrack run`` (Zenoh, the control socket).

Spawned and supervised by the real-time process (``daemon/runtime/face.py``); it reaches the loop
only through shared memory (``daemon/runtime/shm.py``) via ``ShmHandle`` (``handle.py``) and is
started as ``python -m daemon.companion`` (``main.py``). docs/architecture.md, "Processes".
"""
