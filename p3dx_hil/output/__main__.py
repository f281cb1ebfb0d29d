"""`python -m p3dx_hil.output`: the live dashboard's own process (`p3dx_hil.output.display`).

Ctrl-C and SIGTERM are the run's process's to act on (it stops the robots, then sends the final tick): ignored
here from before the first import, so that one reaching the whole process group never leaves a traceback.
"""

import signal

for _sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(_sig, signal.SIG_IGN)

import sys  # noqa: E402

from p3dx_hil.output.display import main  # noqa: E402

sys.exit(main())
