import sys

from irhandeye.cli import main

sys.exit(main())
