import sys

from dexdrake.cli.main import main

sys.exit(main())
