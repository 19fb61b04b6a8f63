"""The I/O kit of the process shells: sockets and transports, the real-time clock,
the Rerun sink, process life-cycle and flags. It imports only the floor (``common``)."""
