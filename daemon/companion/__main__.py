"""``python -m daemon.companion``: see ``daemon.companion.main``."""

import sys

from daemon.companion.main import main

sys.exit(main())
