"""The command line and what it drives: ``cli`` (the ``glpipe`` command), ``batch`` (many scenes,
all cores), ``gallery``, ``watch`` and the progress display."""
