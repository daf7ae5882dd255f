"""Zenoh transport: key expressions, typed messages, the client library, the recorder, session settings."""
