import sys

from glpipe.tools.cli import main

sys.exit(main())
