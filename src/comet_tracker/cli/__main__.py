"""``python -m comet_tracker.cli`` is the same as the ``comet-tracker`` command."""
import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
