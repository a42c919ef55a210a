"""ttbot domain core: pure, synchronous code (time and inputs are arguments, no I/O loops)."""
