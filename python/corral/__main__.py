"""`python -m corral ...` (what `torchrun -m corral train ...` runs): the `corral` command."""

import sys

from corral.cli import main

sys.exit(main())
