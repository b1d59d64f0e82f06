"""The shell the nodes share (floor 2): loop and clock, child processes, Zenoh sessions, recording,
series, security. Imports the core (floor 1) only; never a side or common.app.
"""
