"""netem's I/O: the UDP proxy and the Zenoh relay that drive the sans-IO impairment engine
(:mod:`netem.engine`), the service around them, the CLI, ``netem-ctl``, the trace files and
the delay probe. Nothing in the cores of ``netem`` imports this package (tests/layers.py).
"""
