"""Network emulation of the WSN of the seed paper, section 2.1.

* :mod:`netem.delay` -- eq. (2), shifted exponential delay (optionally truncated);
* :mod:`netem.loss` -- eqs. (3)-(4), Bernoulli dropouts;
* :mod:`netem.stages` -- the impairment stages of a link (loss, burst loss, duplication, delay,
  the rate limit with its queue), each with its parameters, random streams and statistics;
* :mod:`netem.link` -- one direction, sans-IO (a :class:`common.core.Core`), seeded;
* :mod:`netem.shell.trace` -- CSV traces of the per-datagram fate;
* :mod:`netem.engine` -- the links of one emulator and its control protocol, sans-IO;
* :mod:`netem.bucket` -- the token bucket of ``--max-rate`` and of the release spin, sans-IO;
* :mod:`netem.shell.service` -- the asyncio driver both ports share (timer, control, trace, stats);
* :mod:`netem.shell.flags` / :mod:`netem.shell.outputs` -- the ports' flags, and their sockets,
  files and shutdown;
* :mod:`netem.shell.proxy` / :mod:`netem.shell.zenoh_relay` -- the UDP and Zenoh ports of
  the engine;
* :mod:`netem.shell.cli` / ``python -m netem`` -- both ports behind one set of flags;
* :mod:`netem.shell.ctl` / ``python -m netem.shell.ctl`` -- live reconfiguration of a running proxy;
* :mod:`netem.shell.probe` -- a loopback load generator and delay meter (tests, benchmark).
"""
