"""``python -m experiments.evaluate`` (``experiments.evaluate.cli``)."""
import sys

from experiments.evaluate.cli import main

if __name__ == "__main__":
    sys.exit(main())
