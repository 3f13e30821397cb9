import sys

from prosim.cli import main

sys.exit(main())
