#!/usr/bin/env python
"""``python run.py <job> [options]`` in a checkout: the same command as ``farmer-abm``.

The command line lives in :mod:`scenarios.cli`; this file only calls it, so that it works in
a checkout before or without installation.
"""

import sys

from scenarios.cli import main

if __name__ == "__main__":
    sys.exit(main(prog="run.py"))
