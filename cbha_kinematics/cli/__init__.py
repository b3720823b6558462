"""The `cbha` command: argument parsing and printing only; every computation lives in the core."""
