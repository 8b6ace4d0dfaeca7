"""The transport: Zenoh sessions, the one service-shell mechanism, health checks.

The only layer (with services/) that imports zenoh.
"""
