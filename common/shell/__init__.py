"""Imperative shell pieces of the nodes: scheduling, I/O helpers."""
