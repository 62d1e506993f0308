"""Unit tests: pure code only, no processes, sockets or Zenoh sessions (tests/integration has those)."""
