"""``python -m toolbox.cli``: the qpid CLI."""

from toolbox.cli import main

main()
