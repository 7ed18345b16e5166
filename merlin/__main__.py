import sys

from merlin.cli import main

sys.exit(main())
