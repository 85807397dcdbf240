import sys

from designopt.cli.main import main

sys.exit(main())
