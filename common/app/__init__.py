"""The composition root (floor 4): CLI, scenarios, builders, lock-step loop, demo, run report, launcher.

The only package that imports the sides (master/, slave/, netem/); nothing imports it but the
`teleop` entry point, tests and bench.
"""
