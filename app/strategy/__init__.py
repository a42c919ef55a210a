"""Strategy engine: landing-point designation (Cid), return planning, learning-based landing control."""
