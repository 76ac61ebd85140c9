"""The loop outside Python: the real-time runner, the plant server, software-in-the-loop runs
and FMI co-simulation units.

- :mod:`.protocol`: the datagram and serial frame between a runner and a plant;
- :mod:`.plant`: the loop without its controller, compiled (what the plant server runs);
- :mod:`.server`: the plant server (UDP or a serial line, lock-step or real time);
- :mod:`.runner`: the C99 + POSIX runner generated beside the exported controller;
- :mod:`.sil`: a runner against the plant server, logged, timed and compared with ``simulate``;
- :mod:`.fmu`: FMI 2.0 co-simulation FMUs of the controller and of the plant;
- :mod:`.quanser`: the runner's back-end for Quanser's HIL SDK, where it is installed.
"""

__all__: list[str] = []
