"""`python -m sgpose_cli`: the `sgpose` command (what parallel workers run)."""

from sgpose_cli.cli.main import main

main()
