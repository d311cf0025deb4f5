"""Foxglove live: the platform on a Foxglove WebSocket server (`omnilab foxglove`).

`view.py` is the pure part (which live sources feed which topic, the messages they become);
`server.py` the shell (foxglove-sdk's server, the Zenoh subscriptions). docs/ECOSYSTEM.md.
"""
