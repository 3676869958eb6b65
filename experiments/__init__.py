"""The command-line tools of domcur-jax, one subpackage or module per job: ``train``
(``python -m experiments.run``), ``evaluate``, ``render`` and ``identify``; beneath them
``run_dir`` (reading a run directory), ``collectors`` (the evaluation's collectors),
``configs`` (presets), ``summaries``, ``plots`` and ``cli`` (what every tool shares)."""
