import sys

from sensor_node.process import main

sys.exit(main())
