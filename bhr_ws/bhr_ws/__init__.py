"""Workspace tooling: the ``bhr`` command, node-graph process management and the test harness."""
