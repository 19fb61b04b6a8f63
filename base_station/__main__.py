"""`python -m base_station`: the base station process (as `wsn-ugv base`)."""

import sys

from base_station.process import main

sys.exit(main())
