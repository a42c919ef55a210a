"""Typed messages for the topics of the system and their msgpack wire format."""
