import sys

from mavsearch.cli import main

sys.exit(main())
