"""The paper's evaluation (``python -m experiments.evaluate``): ``plan`` decides what to do,
``policies`` trains the learned collectors no run gave, ``seed`` evaluates one seed,
``evaluation`` runs it all and writes ``tables`` and figures; ``settings`` holds the sizes."""
