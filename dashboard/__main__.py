"""``python -m dashboard``: serve the dashboard (see :func:`dashboard.serve`)."""

import sys

from .server import main

sys.exit(main())
