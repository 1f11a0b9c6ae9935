"""selflearn CLI commands (evaluate); being written."""
