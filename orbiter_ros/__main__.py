"""``python -m orbiter_ros`` is the ``orbiter`` command."""

import sys

from orbiter_ros.cli import main

sys.exit(main())
