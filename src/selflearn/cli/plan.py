"""selflearn CLI commands (plan); being written."""
