"""Perception: cameras, frame sources, ball detection and triangulation."""
