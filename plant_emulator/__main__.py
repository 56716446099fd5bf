"""``python -m plant_emulator``: the same command line as ``hydrotrack-emulator`` (``plant_emulator/cli.py``)."""

import sys

from plant_emulator.cli import main

sys.exit(main())
