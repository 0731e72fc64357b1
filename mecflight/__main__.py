import sys

from mecflight.cli import main

sys.exit(main())
