import sys

from wsn_ugv.app.cli import main

sys.exit(main())
