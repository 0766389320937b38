import sys

from reachsafe.cli import main

sys.exit(main())
