"""Motion service, robot bridges and the operator console (built in later issues)."""
