import sys

from nanoscan.cli import main

sys.exit(main())
