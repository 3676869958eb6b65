"""``python -m experiments.render`` (``experiments.render.cli``)."""
import sys

from experiments.render.cli import main

if __name__ == "__main__":
    sys.exit(main())
