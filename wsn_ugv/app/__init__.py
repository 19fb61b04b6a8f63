"""The app: the virtual-time runner, the CLI and the orchestration of the processes
(demo, table1, the design report, summarize). The only layer that may import every other."""
