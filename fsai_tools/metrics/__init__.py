"""Pure metric functions (numpy only, no I/O)."""
