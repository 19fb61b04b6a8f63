"""`python -m base_station`: the base station process (as `wsn-ugv base`)."""

import sys

from base_station.shell import main

sys.exit(main())
