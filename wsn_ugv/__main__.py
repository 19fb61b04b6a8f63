"""`python -m wsn_ugv`: the `wsn-ugv` command line."""

import sys

from wsn_ugv.app.cli import main

sys.exit(main())
