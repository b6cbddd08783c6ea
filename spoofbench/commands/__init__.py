"""One module per ``spoofbench`` subcommand; see :mod:`spoofbench.cli`."""
