"""``python -m bhr_ws.report RUN_DIR``: (re)write a run folder's ``report.html``."""

import sys

from bhr_ws.report import main

sys.exit(main())
