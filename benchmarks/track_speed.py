"""End-to-end and per-stage tracking speed: the table of ``comet-tracker bench``, same flags.

    python benchmarks/track_speed.py [--model NAME|PATH] [--frames N] [--threads T] [--device D] [--real DIR]

See ``comet_tracker.eval.speed`` for what is measured and how.
"""
import sys

from comet_tracker.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
