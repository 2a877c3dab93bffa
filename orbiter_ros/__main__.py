"""``python -m orbiter_ros`` is the ``orbiter`` command."""

import sys

from orbiter_ros.cli import main

if __name__ == "__main__":  # not in a process that multiprocessing's spawn starts (the plot worker)
    sys.exit(main())
