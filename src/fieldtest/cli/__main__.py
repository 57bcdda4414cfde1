"""``python -m fieldtest.cli``: the same as the ``fieldtest`` command."""

from fieldtest.cli.main import main

main()
