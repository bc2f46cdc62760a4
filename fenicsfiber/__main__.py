import sys

from fenicsfiber.cli import main

sys.exit(main())
