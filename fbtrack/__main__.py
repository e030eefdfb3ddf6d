import sys

from fbtrack.cli import main

sys.exit(main())
