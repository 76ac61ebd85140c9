#!/usr/bin/env python3
"""The closed-loop benchmark as a script: the same as ``twinrotor bench`` (same options)."""

import sys

from twinrotor.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
