"""Training runs (``python -m experiments.run``): ``plan`` decides what to do, ``start`` and
``loop`` train, ``files`` keeps a run directory's logs and checkpoints, ``seeds`` batches
seeds into one vmapped train_step, ``summary`` evaluates the trained policy."""
