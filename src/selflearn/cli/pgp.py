"""selflearn CLI commands (pgp); being written."""
