"""Presentation: the ``fieldtest`` command line. One module per stage group."""
