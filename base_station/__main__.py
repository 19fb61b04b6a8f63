import sys

from base_station.process import main

sys.exit(main())
