"""selflearn CLI commands (rl); being written."""
