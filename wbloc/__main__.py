import sys

from wbloc.cli import main

sys.exit(main())
