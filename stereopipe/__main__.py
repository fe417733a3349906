"""``python -m stereopipe`` runs the CLI."""

from stereopipe.cli import main

main()
