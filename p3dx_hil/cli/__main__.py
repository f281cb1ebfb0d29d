"""`python -m p3dx_hil.cli`: the `p3dx-hil` command."""

import sys

from p3dx_hil.cli import main

sys.exit(main())
