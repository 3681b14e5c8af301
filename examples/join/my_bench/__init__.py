"""An example package that adds its own algorithm to gcg-bench (docs/protocol.md, "Join the
benchmark")."""
