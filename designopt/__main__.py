"""`python -m designopt COMMAND CONFIG`: the same as the `designopt` command."""
import sys

from designopt.cli import main

sys.exit(main())
