"""The ``gdance`` command line: :mod:`.main` builds the parser from one module per group of
commands; :mod:`.args` holds the argument types they share."""
