"""wsn-ugv above the floor and the cores: the I/O kit (``wsn_io``) and the app
(``wsn_ugv.app``: the virtual-time runner, the CLI and the orchestration).

The layers and the rule that binds them are in docs/design.md and tests/test_layers.py.
"""
