"""``python -m experiments.run``: train an exploration policy and summarise it (``experiments.train``)."""
import sys

from experiments.train.cli import main

if __name__ == "__main__":
    sys.exit(main())
