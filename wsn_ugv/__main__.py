"""`python -m wsn_ugv`: the `wsn-ugv` command line."""

from wsn_ugv.app.cli import entry

entry()
