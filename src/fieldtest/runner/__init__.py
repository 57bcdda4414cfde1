"""Orchestration: which stages run, for which runs, and what happens when one fails."""
