"""Thin process shells: each wires sockets and a poller loop to objects of app/."""
