"""Reports: HTML and PDF from stored stage outputs."""
