"""`python -m sensor_node`: the sensor node process (as `wsn-ugv sensor`)."""

import sys

from sensor_node.shell import main

sys.exit(main())
