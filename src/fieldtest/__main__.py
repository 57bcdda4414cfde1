"""``python -m fieldtest``: the same as the ``fieldtest`` command."""

from fieldtest.cli.main import main

main()
